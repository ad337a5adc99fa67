"""Demo files: bundled demos, validation naming the field, seeded random demonstrations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.common.errors import BadRequest
from services.contracts.demo import (
    bundled_demos,
    load_demo,
    rest_height,
    spawn_requests,
    to_jsonable,
    true_subgoals,
)
from services.evaluation.random_demos import random_demo


def test_bundled_demos_load_and_are_listed():
    names = {d["name"]: d for d in bundled_demos()}
    assert {"fig8", "short", "detour"} <= set(names)
    for name, d in names.items():
        assert Path(d["path"]).is_file() and d["description"]
        demo = load_demo(name)
        assert demo["name"] == name and demo["waypoints"]


def test_fig8_is_the_papers_demonstration():
    demo = load_demo("fig8")
    assert demo["object"]["shape"] == "sphere"  # rollable
    pts = np.array([s["position"] for s in true_subgoals(demo)])
    d = np.diff(pts, axis=0)
    assert abs(d[0, 2] - 0.21) < 0.015 and np.abs(d[0, :2]).max() < 0.02  # lift ~21 cm
    assert abs(d[1, 2] - 0.13) < 0.015 and abs(d[1, 1] - 0.09) < 0.015  # up 13, left 9
    assert abs(d[2, 1] + 0.21) < 0.015 and abs(d[2, 2]) < 0.03  # right 21 in the air
    assert abs(pts[4, 2] - rest_height(demo["object"])) < 1e-9  # put down on the table
    wps = demo["waypoints"]
    assert wps[-1]["out_of_view"] and not any(w["out_of_view"] for w in wps[:-1])
    assert sum(w["pause"] > 0 for w in wps[:-1]) == 4  # 4 sub-goals + the out-of-view goal
    lifted = pts[1:4]
    assert (0.5 <= lifted[:, 0]).all() and (lifted[:, 0] <= 0.7).all()
    assert (np.abs(pts[:5, 1]) <= 0.25).all() and pts[:, 2].max() <= 0.40


def test_detour_has_an_obstacle_between_start_and_goal():
    demo = load_demo("detour")
    assert len(demo["scene"]) == 1
    obstacle = demo["scene"][0]
    h = 2 * rest_height(obstacle["object"])
    assert 0.10 <= h <= 0.14
    pts = np.array([s["position"] for s in true_subgoals(demo)])
    ys = sorted([pts[0, 1], pts[-1, 1]])
    spot_y = pts[0, 1] - demo["start"][1]
    assert ys[0] < spot_y + obstacle["start"][1] < ys[1]  # the obstacle stands in between
    bottom = pts[:, 2] - rest_height(demo["object"])
    assert bottom.max() > h + 0.03  # carried over it
    reqs = spawn_requests(demo)
    assert [r["shape"]["shape"] for r in reqs] == ["box", "cylinder"]


def _write(tmp_path: Path, raw: dict | str) -> str:
    p = tmp_path / "d.json"
    p.write_text(raw if isinstance(raw, str) else json.dumps(raw))
    return str(p)


GOOD = {"object": {"shape": "sphere", "size": [0.04]},
        "waypoints": [{"move": [0, 0, 0.1]}, {"move": [0, 0.1, 0]}, {"move": [0, 0, -0.1]}]}


def test_defaults_filled_and_name_from_file(tmp_path):
    demo = load_demo(_write(tmp_path, GOOD))
    assert demo["name"] == "d" and demo["initial_pause"] == 2.0 and demo["final_pause"] == 2.0
    assert demo["object"]["mass"] == 0.1 and demo["object"]["lying"] is False
    assert demo["waypoints"][0]["duration"] == 1.5 and demo["waypoints"][0]["pause"] == 0.0
    assert np.allclose(demo["start"], 0.0) and demo["scene"] == []
    assert load_demo(to_jsonable(demo))["waypoints"][1]["move"].tolist() == [0, 0.1, 0]


def _bad(**change) -> dict:
    raw = json.loads(json.dumps(GOOD))
    for path, value in change.items():
        node = raw
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        node[keys[-1]] = value
    return raw


@pytest.mark.parametrize("raw,field", [
    (_bad(waypoints__2__duration="slow"), "waypoints[2].duration"),
    (_bad(waypoints__2__duration=0.0), "waypoints[2].duration"),
    (_bad(waypoints__1__pause=-1.0), "waypoints[1].pause"),
    (_bad(waypoints__0__move=[0, 0]), "waypoints[0].move"),
    (_bad(waypoints__0__out_of_view="yes"), "waypoints[0].out_of_view"),
    (_bad(waypoints__0__speed=1.0), "waypoints[0].speed"),
    (_bad(waypoints=[]), "waypoints"),
    (_bad(object__size=[0.04, 0.1]), "object.size"),
    (_bad(object__size=[0.5]), "object.size[0]"),
    (_bad(object__shape="torus"), "object.shape"),
    (_bad(object__shape="box", object__size=[0.05, 0.05, 0.05], object__lying=True),
     "object.lying"),
    (_bad(object__shape="urdf"), "object.urdf"),
    (_bad(object__mass=0.0), "object.mass"),
    (_bad(start=[0.0, 0.9]), "start"),
    (_bad(initial_pause=-2), "initial_pause"),
    (_bad(scene=[{"object": {"shape": "cylinder", "size": [0.02]}}]), "scene[0].object.size"),
])
def test_bad_demo_names_the_field(tmp_path, raw, field):
    with pytest.raises(BadRequest) as info:
        load_demo(_write(tmp_path, raw))
    assert info.value.field == field, info.value


def test_bad_files_and_names(tmp_path):
    for arg in ("no_such_demo", str(tmp_path / "missing.json"), ""):
        with pytest.raises(BadRequest) as info:
            load_demo(arg)
        assert info.value.field == "demo"
    with pytest.raises(BadRequest) as info:
        load_demo(_write(tmp_path, '{"object": {"shape": "sphere",'))
    assert info.value.field == "demo" and "line" in info.value.message


def test_random_demo_is_seeded_and_same_path_without_pauses():
    """The generator's own tests are tests/unit/test_random_demos.py; here: the demo API."""
    for seed in range(10):
        a, b = random_demo(seed, pauses=True), random_demo(seed, pauses=False)
        assert to_jsonable(a)["waypoints"] == to_jsonable(random_demo(seed, True))["waypoints"]
        assert [w["move"].tolist() for w in a["waypoints"]] == [
            w["move"].tolist() for w in b["waypoints"]]
        assert 2 <= len(a["waypoints"]) <= 4 and all(w["pause"] == 0 for w in b["waypoints"])
        assert spawn_requests(a)[0]["shape"]["shape"] == a["object"]["shape"]
    assert to_jsonable(random_demo(1))["waypoints"] != to_jsonable(random_demo(2))["waypoints"]
