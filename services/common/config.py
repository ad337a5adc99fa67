"""Bus settings and service configuration, loaded the same way for every program.

Precedence, lowest first: dataclass defaults < the ``[section]`` of a TOML config file
(``--config`` / ``SCAFFOLD_CONFIG``) < environment ``SCAFFOLD_<SECTION>_<FIELD>`` <
``--set field=value`` on the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import importlib
import os
import re
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from services.common.errors import ConfigError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7448"
DEFAULT_NS = "default"
DEFAULT_DATA_DIR = ".scaffold"

_NS_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_EP_RE = re.compile(r"^(tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")
_LOOPBACK_RE = re.compile(r"^(127\.\d{1,3}\.\d{1,3}\.\d{1,3}|localhost|\[::1\])$")

T = TypeVar("T")


def _check_endpoint(field_name: str, endpoint: str, remote_ok: bool) -> re.Match:
    m = _EP_RE.match(endpoint)
    if not m:
        raise ConfigError(field_name, f"{endpoint!r} is not an endpoint tcp/HOST:PORT or "
                                      "tls/HOST:PORT (e.g. tcp/127.0.0.1:7448)")
    if not 0 < int(m.group(3)) < 65536:
        raise ConfigError(field_name, f"port {m.group(3)} out of range")
    if not _LOOPBACK_RE.match(m.group(2)) and not remote_ok:
        raise ConfigError(field_name, f"{endpoint!r} is not a loopback address: a stack "
                          "reaches other machines only with --allow-remote (bus.allow_remote)"
                          " and authentication on (a credentials file in the data dir)")
    return m


@dataclasses.dataclass(frozen=True)
class BusConfig:
    """Where the router listens, which namespace a stack uses, and how a session logs in.

    ``credentials`` is the stack's credentials file (``services.common.auth``): when it
    exists as the session opens, the session logs in as ``role`` (and a router demands a
    login from every session). TLS: ``tls/HOST:PORT`` endpoints with ``tls_root_ca`` (the
    CA that signed the router's certificate); a router also needs ``tls_cert`` and
    ``tls_key``, and with ``tls_mtls`` every client presents its own pair as well.
    ``peers``: other hosts' routers this router connects to (two hosts).
    """

    endpoint: str = DEFAULT_ENDPOINT
    ns: str = DEFAULT_NS
    role: str = "orchestrator"
    credentials: str | None = None
    tls_root_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    tls_mtls: bool = False
    allow_remote: bool = False
    peers: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        remote_ok = self.allow_remote and self.authenticated
        for i, ep in enumerate((self.endpoint, *self.peers)):
            m = _check_endpoint("endpoint" if i == 0 else "peers", ep, remote_ok)
            if m.group(1) == "tls" and not self.tls_root_ca:
                raise ConfigError("tls_root_ca", f"{ep} is a TLS endpoint: set bus.tls_root_ca"
                                  " (the CA certificate that signed the router's)")
        for name in ("tls_root_ca", "tls_cert", "tls_key"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise ConfigError(name, f"no such file {path}")
        if self.tls_mtls and not (self.tls_cert and self.tls_key):
            raise ConfigError("tls_mtls", "mutual TLS needs tls_cert and tls_key")
        if not _NS_RE.match(self.ns):
            raise ConfigError("ns", f"{self.ns!r}: use 1-64 letters, digits, '_' or '-'")

    @property
    def port(self) -> int:
        return int(self.endpoint.rsplit(":", 1)[1])

    @property
    def authenticated(self) -> bool:
        return self.credentials is not None and Path(self.credentials).is_file()


def add_common_args(parser: argparse.ArgumentParser, *, set_help: str | None = None
                    ) -> argparse.ArgumentParser:
    """The flags every scaffold program takes (``set_help``: a command's own --set meaning)."""
    parser.add_argument(
        "--endpoint", help=f"router endpoint (env SCAFFOLD_ENDPOINT, default {DEFAULT_ENDPOINT})"
    )
    parser.add_argument("--ns", help=f"key-space namespace (env SCAFFOLD_NS, default {DEFAULT_NS})")
    parser.add_argument(
        "--data-dir", help="learner state directory (env SCAFFOLD_DATA_DIR, default ./.scaffold)"
    )
    parser.add_argument("--config", help="TOML config file (env SCAFFOLD_CONFIG)")
    parser.add_argument("--role", help="the login a client uses from the stack's credentials: "
                        "orchestrator (default) or observer, which may read but not actuate "
                        "nor write (env SCAFFOLD_ROLE)")
    parser.add_argument("--allow-remote", action="store_true", default=None,
                        help="allow a non-loopback endpoint (needs the stack's credentials; "
                        "env SCAFFOLD_ALLOW_REMOTE)")
    parser.add_argument("--peer", action="append", metavar="ENDPOINT",
                        help="a router: connect to another host's router (repeatable; env "
                        "SCAFFOLD_PEERS, comma-separated)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=set_help or (
                            "override one config field (repeatable); from the scaffold CLI "
                            "SECTION.FIELD=VALUE, e.g. sim.range_noise_m=0.02, for the stack "
                            "it starts"))
    parser.add_argument("--log-level", default=os.environ.get("SCAFFOLD_LOG_LEVEL", "INFO"),
                        help="DEBUG, INFO, WARNING, ... (env SCAFFOLD_LOG_LEVEL, default INFO)")
    return parser


def _config_file(args: argparse.Namespace | None) -> dict:
    path = (getattr(args, "config", None) if args else None) or os.environ.get("SCAFFOLD_CONFIG")
    if not path:
        return {}
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError("config", f"no such file {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"{path}: {exc}") from exc


def bus_config_from_args(args: argparse.Namespace | None = None, *,
                         role: str | None = None) -> BusConfig:
    """CLI > environment > config file [bus] > defaults; the credentials file is the data
    dir's (``services.common.auth.credentials_path``), ``role`` the login it uses."""
    from services.common.auth import credentials_path

    file_bus = _config_file(args).get("bus", {})

    def pick(name: str, env: str, default: Any = None) -> Any:
        return ((getattr(args, name, None) if args else None) or os.environ.get(env)
                or file_bus.get(name) or default)

    peers = pick("peer", "SCAFFOLD_PEERS", ())
    if isinstance(peers, str):
        peers = tuple(p for p in peers.split(",") if p)
    allow_remote = pick("allow_remote", "SCAFFOLD_ALLOW_REMOTE", False)
    return BusConfig(
        endpoint=pick("endpoint", "SCAFFOLD_ENDPOINT", DEFAULT_ENDPOINT),
        ns=pick("ns", "SCAFFOLD_NS", DEFAULT_NS),
        role=role or pick("role", "SCAFFOLD_ROLE", "orchestrator"),
        credentials=str(credentials_path(data_dir_from_args(args))),
        tls_root_ca=pick("tls_root_ca", "SCAFFOLD_TLS_ROOT_CA"),
        tls_cert=pick("tls_cert", "SCAFFOLD_TLS_CERT"),
        tls_key=pick("tls_key", "SCAFFOLD_TLS_KEY"),
        tls_mtls=_coerce("bus.tls_mtls", bool, pick("tls_mtls", "SCAFFOLD_TLS_MTLS", False)),
        allow_remote=_coerce("bus.allow_remote", bool, allow_remote),
        peers=tuple(peers),
    )


def data_dir_from_args(args: argparse.Namespace | None = None) -> Path:
    raw = (
        (getattr(args, "data_dir", None) if args else None)
        or os.environ.get("SCAFFOLD_DATA_DIR")
        or _config_file(args).get("bus", {}).get("data_dir")
        or DEFAULT_DATA_DIR
    )
    return Path(raw).expanduser().resolve()


def _coerce(name: str, tp: Any, raw: Any) -> Any:
    """Turn a string (env, --set) or TOML value into the field's declared type."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if raw is None or (isinstance(raw, str) and raw.lower() in ("none", "null", "")):
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(name, inner[0], raw)
    try:
        if tp is bool:
            if isinstance(raw, bool):
                return raw
            if str(raw).lower() in ("1", "true", "yes", "on"):
                return True
            if str(raw).lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"not a boolean: {raw!r}")
        if tp in (int, float, str):
            return tp(raw)
        if origin is tuple:
            items = raw if isinstance(raw, (list, tuple)) else [s for s in str(raw).split(",") if s]
            elem = args[0] if args else float
            return tuple(_coerce(name, elem, x) for x in items)
    except (TypeError, ValueError) as exc:
        raise ConfigError(name, f"cannot read {raw!r} as {getattr(tp, '__name__', tp)}") from exc
    return raw


def load_config(cls: type[T], args: argparse.Namespace | None, section: str) -> T:
    """Build a config dataclass from defaults, file section, environment and --set."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    values: dict[str, Any] = {}
    for k, v in _config_file(args).get(section, {}).items():
        if k not in fields:
            raise ConfigError(f"{section}.{k}", f"unknown field (known: {sorted(fields)})")
        values[k] = _coerce(f"{section}.{k}", hints[k], v)
    prefix = f"SCAFFOLD_{section.upper()}_"
    for env_key, v in os.environ.items():
        if env_key.startswith(prefix):
            k = env_key[len(prefix):].lower()
            if k in fields:
                values[k] = _coerce(env_key, hints[k], v)
    for item in (getattr(args, "set", None) or []) if args else []:
        if "=" not in item:
            raise ConfigError("--set", f"{item!r} is not KEY=VALUE")
        k, v = item.split("=", 1)
        k = k.strip().replace("-", "_")
        if k not in fields:
            raise ConfigError(f"--set {k}", f"unknown field of {section} (known: {sorted(fields)})")
        values[k] = _coerce(k, hints[k], v)
    return cls(**values)


# --- one service's config field from outside: ``--set SECTION.FIELD=VALUE`` -----------------

#: each service's config section and its dataclass (module, class), imported on demand
SECTIONS: dict[str, tuple[str, str]] = {
    "sim": ("services.sim.config", "SimConfig"),
    "perception": ("services.perception.config", "PerceptionConfig"),
    "force_control": ("services.force_control.config", "ForceControlConfig"),
    "affordance": ("services.affordance.config", "AffordanceConfig"),
    "imitation": ("services.imitation.config", "ImitationConfig"),
    "recorder": ("services.recorder.config", "RecorderConfig"),
}


def config_class(section: str) -> type:
    mod, name = SECTIONS[section]
    return getattr(importlib.import_module(mod), name)


def env_name(section: str, name: str) -> str:
    """The variable load_config reads for one field: SCAFFOLD_<SECTION>_<FIELD>."""
    return f"SCAFFOLD_{section.upper()}_{name.upper()}"


def normalise_key(key: str) -> str:
    """``Sim.Range-Noise-M`` -> ``sim.range_noise_m``; ``camera-only`` -> ``camera_only``."""
    key = key.strip()
    if "." in key:
        section, _, name = key.partition(".")
        return f"{section.strip().lower()}.{name.strip().lower().replace('-', '_')}"
    return key.replace("-", "_")


def service_override(key: str, value: str) -> tuple[str, str]:
    """``section.field`` = value checked against the service's config dataclass (the
    service's own reading of it); returns the environment variable that carries it to the
    service's process. ConfigError naming the key when anything is wrong."""
    section, _, name = key.partition(".")
    if section not in SECTIONS:
        raise ConfigError(f"--set {key}", f"unknown service section {section!r} (known: "
                                          f"{', '.join(SECTIONS)})")
    cls = config_class(section)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    if name not in names:
        near = difflib.get_close_matches(name, names, n=1)
        raise ConfigError(f"--set {key}", f"{cls.__name__} has no field {name!r}"
                          + (f" (did you mean {section}.{near[0]}?)" if near else "")
                          + f"; see services/{section}/config.py")
    hint = typing.get_type_hints(cls)[name]
    try:
        cls(**{name: _coerce(key, hint, value)})
    except ConfigError as exc:
        raise ConfigError(f"--set {key}={value}", exc.message) from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"--set {key}={value}", str(exc)) from exc
    return env_name(section, name), value


def effective_configs() -> dict[str, Any]:
    """Every service's config as its process would load it here (file, environment)."""
    return {section: dataclasses.asdict(load_config(config_class(section), None, section))
            for section in SECTIONS}
