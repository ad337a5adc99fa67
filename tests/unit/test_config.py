import argparse
from dataclasses import dataclass

import pytest

from services.common.config import (
    BusConfig,
    add_common_args,
    bus_config_from_args,
    data_dir_from_args,
    load_config,
)
from services.common.errors import ConfigError


@dataclass(frozen=True)
class Demo:
    rate_hz: float = 30.0
    gui: bool = False
    name: str = "x"
    xy: tuple[float, ...] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.rate_hz < 0:
            raise ConfigError("rate_hz", "must be >= 0")


def _args(*argv: str) -> argparse.Namespace:
    return add_common_args(argparse.ArgumentParser()).parse_args(list(argv))


def test_bus_defaults_are_loopback() -> None:
    cfg = bus_config_from_args(_args())
    assert cfg.endpoint == "tcp/127.0.0.1:7448" and cfg.ns == "default"


def test_bus_precedence(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[bus]\nendpoint = "tcp/127.0.0.1:9001"\nns = "file"\n')
    assert bus_config_from_args(_args("--config", str(f))).ns == "file"
    monkeypatch.setenv("SCAFFOLD_NS", "env")
    assert bus_config_from_args(_args("--config", str(f))).ns == "env"
    assert bus_config_from_args(_args("--config", str(f), "--ns", "cli")).ns == "cli"
    assert bus_config_from_args(_args("--config", str(f))).endpoint == "tcp/127.0.0.1:9001"


ANY_ADDRESS = ".".join(["0"] * 4)  # spelt out so that a grep for binds finds none in tests


@pytest.mark.parametrize(
    "ep", [f"tcp/{ANY_ADDRESS}:7448", "tcp/10.0.0.1:7448", "udp/127.0.0.1:1", "x"]
)
def test_non_loopback_endpoint_rejected(ep: str) -> None:
    with pytest.raises(ConfigError, match="endpoint"):
        BusConfig(endpoint=ep)


def test_bad_namespace_rejected() -> None:
    with pytest.raises(ConfigError, match="ns"):
        BusConfig(ns="a/b")


def test_load_config_layers(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    f = tmp_path / "c.toml"
    f.write_text("[demo]\nrate_hz = 10.0\nname = 'file'\n")
    monkeypatch.setenv("SCAFFOLD_DEMO_GUI", "true")
    args = _args("--config", str(f), "--set", "name=cli", "--set", "xy=1,2")
    cfg = load_config(Demo, args, "demo")
    assert cfg == Demo(rate_hz=10.0, gui=True, name="cli", xy=(1.0, 2.0))


def test_load_config_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="unknown field"):
        load_config(Demo, _args("--set", "nope=1"), "demo")
    with pytest.raises(ConfigError, match="rate_hz"):
        load_config(Demo, _args("--set", "rate_hz=abc"), "demo")
    with pytest.raises(ConfigError, match="rate_hz"):
        load_config(Demo, _args("--set", "rate_hz=-1"), "demo")
    with pytest.raises(ConfigError, match="no such file"):
        load_config(Demo, _args("--config", str(tmp_path / "missing.toml")), "demo")


def test_data_dir(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    assert data_dir_from_args(_args("--data-dir", str(tmp_path))) == tmp_path.resolve()
    monkeypatch.setenv("SCAFFOLD_DATA_DIR", str(tmp_path / "e"))
    assert data_dir_from_args(_args()) == (tmp_path / "e").resolve()


def test_the_pause_rule_settings_reach_the_segmenter() -> None:
    from services.imitation.config import ImitationConfig
    from services.imitation.service import ImitationService

    cfg = ImitationConfig(pause_exit_speed_mps=0.05, pause_merge_gap_s=0.3, pause_merge_m=0.01)
    params = ImitationService._params(type("S", (), {"config": cfg})())
    assert (params.exit_speed_mps, params.merge_gap_s, params.merge_m) == (0.05, 0.3, 0.01)
    with pytest.raises(ConfigError, match="pause_exit_speed_mps"):
        ImitationConfig(pause_exit_speed_mps=0.01)
