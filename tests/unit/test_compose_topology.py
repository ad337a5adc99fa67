"""compose's topology parsing, validation and helpers (no processes)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from deploy import compose
from deploy.compose import LogFollower, Restart, parse_topology
from services.common.errors import ConfigError


def table(**procs: dict) -> dict:
    return {"process": {n: {"command": ["{python}", "-c", "pass"], **p} for n, p in procs.items()}}


def test_shipped_stack_router_first_then_five_services() -> None:
    full = compose.load_topology()
    assert [p.name for p in full.processes if p.optional] == ["recorder"]
    assert full.get("recorder").restart.policy == "no"
    t = full.default()
    assert t.names[0] == "router"
    assert set(t.names[1:]) == {"sim", "perception", "force_control", "affordance", "imitation"}
    assert t.get("router").ready.kind == "tcp"
    for name in t.names[1:]:
        spec = t.get(name)
        assert spec.ready.kind == "alive" and spec.ready_service == name
        assert spec.command[:3] == ("{python}", "-m", f"services.{name}")
        assert spec.restart.policy == "on-failure" and spec.restart.backoff_s == 0.5
        assert spec.depends_on
    assert t.levels()["router"] == 0 and min(t.levels()[n] for n in t.names[1:]) == 1


def test_placeholders_render(tmp_path: Path) -> None:
    stack = compose.Stack("nsx", "tcp/127.0.0.1:17999", tmp_path)
    sim = stack._procs["sim"]
    assert "--ns" in sim.argv and sim.argv[sim.argv.index("--ns") + 1] == "nsx"
    assert sim.argv[sim.argv.index("--data-dir") + 1] == str(tmp_path.resolve())
    assert sim.env["SCAFFOLD_ENDPOINT"] == "tcp/127.0.0.1:17999"
    assert stack.state_dir == tmp_path.resolve() / "compose" / "nsx"


def test_order_follows_dependencies_then_file_order() -> None:
    t = parse_topology(table(c={"depends_on": ["b"]}, a={}, b={"depends_on": ["a"]}, d={}))
    assert t.names == ["a", "b", "c", "d"]
    assert t.subset(["c"]).names == ["a", "b", "c"]
    assert t.levels() == {"a": 0, "b": 1, "c": 2, "d": 0}


@pytest.mark.parametrize(
    ("procs", "field"),
    [
        ({"a": {"depends_on": ["b"]}, "b": {"depends_on": ["a"]}}, "depends_on"),
        ({"a": {"depends_on": ["zz"]}}, "process.a.depends_on"),
        ({"a": {"ready": {"kind": "telepathy"}}}, "process.a.ready.kind"),
        ({"a": {"restart": {"policy": "sometimes"}}}, "process.a.restart.policy"),
        ({"a": {"restart": {"max_restarts": -1}}}, "process.a.restart.max_restarts"),
        ({"a": {"ready": {"kind": "log"}}}, "process.a.ready.pattern"),
        ({"a": {"colour": "red"}}, "process.a.colour"),
        ({"a": {"command": "python x.py"}}, "process.a.command"),
        ({"a": {"env": {"X": 1}}}, "process.a.env.X"),
    ],
)
def test_bad_topology_names_the_field(procs: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_topology(table(**procs))
    assert info.value.field == field


def test_unknown_placeholder_is_an_error(tmp_path: Path) -> None:
    t = parse_topology({"process": {"a": {"command": ["{pyhton}", "x"]}}})
    with pytest.raises(ConfigError, match="unknown placeholder"):
        compose.Stack("n", "tcp/127.0.0.1:17998", tmp_path, topology=t)


def test_backoff_doubles_and_caps() -> None:
    r = Restart(backoff_s=0.5, backoff_max_s=3.0)
    assert [r.delay(n) for n in (1, 2, 3, 4, 5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    assert r.wants_restart(1) and r.wants_restart(-9) and not r.wants_restart(0)
    assert Restart(policy="always").wants_restart(0)
    assert not Restart(policy="no").wants_restart(1)


def test_endpoint_address() -> None:
    assert compose.endpoint_address("tcp/127.0.0.1:7448") == ("127.0.0.1", 7448)
    with pytest.raises(ConfigError):
        compose.endpoint_address("udp/127.0.0.1:7448")


def test_log_follower_prefixes_and_keeps_partial_lines(tmp_path: Path) -> None:
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    a.write_text("one\ntw")
    out = io.StringIO()
    f = LogFollower([("a", a), ("b", b)], out, from_start=True)
    assert f.poll() == 1
    with a.open("a") as fh:
        fh.write("o\n")
    b.write_text("x\n")
    f.poll()
    assert out.getvalue() == "a | one\na | two\nb | x\n"
    a.write_text("new\n")  # truncated / rotated: start over
    f.poll()
    assert out.getvalue().endswith("a | new\n")


def test_status_of_nothing(tmp_path: Path) -> None:
    assert compose.read_state(tmp_path, "nobody") is None
    assert "no stack has run" in compose.format_status(None, "nobody", str(tmp_path))
    assert compose.down(tmp_path, "nobody").startswith("no stack running")


def test_cli_parser() -> None:
    p = compose.build_parser()
    a = p.parse_args(["up", "--detach", "--ns", "x", "--endpoint", "tcp/127.0.0.1:1"])
    assert a.command == "up" and a.detach and a.ns == "x"
    a = p.parse_args(["logs", "sim", "--follow"])
    assert a.name == "sim" and a.follow
    a = p.parse_args(["status", "--json"])
    assert a.json
