"""Demonstration files: what the simulated tutor shows, loaded and validated here.

A demo is JSON (see docs/contract_imitation.md). ``start`` is an offset (m) from the
default object spot; each waypoint ``move`` is relative to the previous waypoint, robot
base frame (x forward, y left, z up); durations and pauses are seconds of sim time. The
last waypoint's own pause merges into ``final_pause`` (the goal state's pause).

Pure data (no pybullet, no bus): the sim's tutor, the orchestrator and the CLI share it, so
a bad file is refused the same way everywhere, with the field named
(``waypoints[2].duration``). The bundled demos are the JSON files in demos/ beside this
module; ``random:SEED`` names are drawn by services/evaluation/random_demos.py.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from services.common.errors import BadRequest
from services.contracts.keys import Field, Schema
from services.contracts.scene import OBJECT_SPOT

DEMOS_DIR = Path(__file__).with_name("demos")
SHAPES = ("sphere", "cylinder", "box")
#: sizes per shape: what each number means, and its bounds (m)
SIZE_NAMES = {"sphere": ("radius",), "cylinder": ("radius", "length"), "box": ("x", "y", "z")}
SIZE_RANGE = {"radius": (0.01, 0.15), "length": (0.01, 0.40), "x": (0.01, 0.40),
              "y": (0.01, 0.40), "z": (0.01, 0.40)}
MASS_RANGE = (0.01, 3.0)
START_RANGE = ((-0.30, 0.40), (-0.45, 0.45))  # keeps spot + start on the table
MAX_WAYPOINTS = 20

OBJECT = Schema("demo.object", [
    Field("shape", "str", choices=(*SHAPES, "urdf"), doc="a primitive, or a URDF file"),
    Field("size", "array", required=False, dtype="float64", shape=(None,), finite=True,
          doc="sphere [r], cylinder [r, length], box [x, y, z]; metres"),
    Field("urdf", "str", required=False, doc="shape urdf: bundled object name or path"),
    Field("mass", "float", required=False, default=0.1, finite=True, min=MASS_RANGE[0],
          max=MASS_RANGE[1], doc="kg"),
    Field("lying", "bool", required=False, default=False, doc="cylinder axis horizontal"),
    Field("friction", "float", required=False, default=0.6, finite=True, min=0.1, max=2.0,
          doc="lateral friction of a primitive (rubber ~1.0, wood/plastic ~0.6)"),
])
WAYPOINT = Schema("demo.waypoint", [
    Field("move", "array", dtype="float64", shape=(3,), finite=True,
          doc="relative to the previous waypoint, robot frame, m"),
    Field("duration", "float", required=False, default=1.5, finite=True, min=0.2, max=30.0,
          doc="s of motion (minimum-jerk profile)"),
    Field("pause", "float", required=False, default=0.0, finite=True, min=0.0, max=30.0,
          doc="s held still at the waypoint; 0 = no pause"),
    Field("out_of_view", "bool", required=False, default=False,
          doc="the tutor carries the object out of the camera's view in this segment"),
])
SCENE_ITEM = Schema("demo.scene_item", [
    Field("object", "map", item=OBJECT),
    Field("start", "array", required=False, default=(0.0, 0.0), dtype="float64", shape=(2,),
          finite=True),
])
DEMO = Schema("demo", [
    Field("object", "map", item=OBJECT),
    Field("start", "array", required=False, default=(0.0, 0.0), dtype="float64", shape=(2,),
          finite=True, doc="offset from the default object spot, m"),
    Field("initial_pause", "float", required=False, default=2.0, finite=True, min=0.0,
          max=30.0),
    Field("waypoints", "list", item=WAYPOINT),
    Field("final_pause", "float", required=False, default=2.0, finite=True, min=0.0,
          max=30.0),
    Field("scene", "list", required=False, item=SCENE_ITEM,
          doc="other objects that stay put (beyond the paper)"),
    Field("name", "str", required=False),
    Field("description", "str", required=False, default=""),
])


def check_shape(spec: dict, field: str) -> dict:
    """Semantic checks of a structurally valid object spec (size count and ranges, urdf)."""
    shape = spec["shape"]
    if shape == "urdf":
        if not spec.get("urdf"):
            raise BadRequest("shape 'urdf' needs a bundled object name or URDF path",
                             f"{field}.urdf")
        return spec
    names = SIZE_NAMES[shape]
    size = spec.get("size")
    if size is None:
        raise BadRequest(f"{shape} needs size [{', '.join(names)}] in metres", f"{field}.size")
    size = np.asarray(size, dtype=float)
    if size.shape != (len(names),):
        raise BadRequest(f"{shape} needs {len(names)} sizes [{', '.join(names)}], "
                         f"got {size.size}", f"{field}.size")
    for i, (n, v) in enumerate(zip(names, size, strict=True)):
        lo, hi = SIZE_RANGE[n]
        if not lo <= v <= hi:
            raise BadRequest(f"{n} must be in [{lo}, {hi}] m, got {v:g}", f"{field}.size[{i}]")
    if spec.get("lying") and shape != "cylinder":
        raise BadRequest("only a cylinder can lie (axis horizontal)", f"{field}.lying")
    out = dict(spec)
    out["size"] = size
    return out


def rest_height(spec: dict) -> float | None:
    """Height of the object's centre above the table when it rests (None for a URDF)."""
    s = spec["shape"]
    if s == "urdf":
        return None
    size = np.asarray(spec["size"], dtype=float)
    if s == "sphere":
        return float(size[0])
    if s == "cylinder":
        return float(size[0] if spec.get("lying") else size[1] / 2)
    return float(size[2] / 2)


def validate_demo(raw: Any, prefix: str = "") -> dict:
    """A demo map, checked and with defaults filled; BadRequest names the field."""
    d = DEMO.validate(raw, prefix=prefix)
    d["object"] = check_shape(d["object"], f"{prefix}object")
    d["scene"] = [dict(it, object=check_shape(it["object"], f"{prefix}scene[{i}].object"))
                  for i, it in enumerate(d["scene"] or [])]
    if not 1 <= len(d["waypoints"]) <= MAX_WAYPOINTS:
        raise BadRequest(f"needs 1 to {MAX_WAYPOINTS} waypoints, got {len(d['waypoints'])}",
                         f"{prefix}waypoints")
    for name, start in [("start", d["start"])] + [
            (f"scene[{i}].start", it["start"]) for i, it in enumerate(d["scene"])]:
        for axis, (lo, hi) in enumerate(START_RANGE):
            if not lo <= start[axis] <= hi:
                raise BadRequest(f"offset {start[axis]:g} m is off the table (allowed "
                                 f"[{lo}, {hi}])", f"{prefix}{name}")
    for i, wp in enumerate(d["waypoints"]):
        if float(np.linalg.norm(wp["move"])) > 1.5:
            raise BadRequest("a move longer than 1.5 m leaves the scene", f"{prefix}waypoints"
                             f"[{i}].move")
    d["start"] = np.asarray(d["start"], dtype=float)
    return d


def _bundled_path(name: str) -> Path:
    return DEMOS_DIR / f"{name}.json"


def load_demo(name_or_path: str | Path | dict) -> dict:
    """A bundled demo by name, a JSON file by path, or a map: validated, defaults filled.
    (Generated ``random:SEED`` names: services.evaluation.random_demos.load_demo.)"""
    if isinstance(name_or_path, dict):
        d = validate_demo(name_or_path)
        d["name"] = d["name"] or "demo"
        return d
    text = str(name_or_path)
    if not text:
        raise BadRequest("empty demo name", "demo")
    bundled = _bundled_path(text)
    path = bundled if ("/" not in text and not text.endswith(".json")) else Path(text)
    path = path.expanduser()
    if not path.is_file():
        names = ", ".join(d["name"] for d in bundled_demos())
        raise BadRequest(f"{text!r} is neither a bundled demo ({names}), a generated one "
                         "(random:SEED[:continuous]) nor a JSON file", "demo")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise BadRequest(f"{path}: not JSON (line {exc.lineno}: {exc.msg})", "demo") from exc
    except OSError as exc:
        raise BadRequest(f"{path}: {exc}", "demo") from exc
    try:
        d = validate_demo(raw)
    except BadRequest as exc:  # which file, and which field of it
        raise BadRequest(f"{path}: {exc.message}", exc.field) from exc
    d["name"] = d["name"] or path.stem
    return d


def bundled_demos() -> list[dict]:
    """[{name, path, description}] of the demos shipped in services/contracts/demos/."""
    out = []
    for p in sorted(DEMOS_DIR.glob("*.json")):
        try:
            desc = str(json.loads(p.read_text()).get("description", ""))
        except (OSError, json.JSONDecodeError, AttributeError):
            desc = "(unreadable)"
        out.append({"name": p.stem, "path": str(p), "description": desc})
    return out


def to_jsonable(demo: dict) -> dict:
    """The demo as plain JSON types (arrays to lists), e.g. to save a random demo."""
    def conv(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [conv(x) for x in v]
        return v
    return conv(demo)


def true_subgoals(demo: dict, spot: tuple[float, float] = OBJECT_SPOT) -> list[dict]:
    """Nominal object centres the demo asks for: [{position, out_of_view, pause}].

    The start (index 0) then one entry per waypoint. Nominal: the tutor's ground truth
    (sim/tutor/play) is what really happened, e.g. where out of view actually was.
    A URDF object's rest height is unknown here: its centre starts at z = 0.
    """
    h = rest_height(demo["object"]) or 0.0
    p = np.array([spot[0] + demo["start"][0], spot[1] + demo["start"][1], h])
    out = [{"position": p.copy(), "out_of_view": False, "pause": float(demo["initial_pause"])}]
    wps = demo["waypoints"]
    for i, wp in enumerate(wps):
        p = p + np.asarray(wp["move"], dtype=float)
        p[2] = max(p[2], h) if not wp["out_of_view"] else p[2]
        pause = float(wp["pause"]) + (float(demo["final_pause"]) if i == len(wps) - 1 else 0.0)
        out.append({"position": p.copy(), "out_of_view": bool(wp["out_of_view"]),
                    "pause": pause})
    return out


def spawn_requests(demo: dict) -> list[dict]:
    """sim/scene/spawn payloads for the demo's object (first) and its scene objects."""
    def one(spec: dict, start: np.ndarray, name: str) -> dict:
        xy = np.asarray(start, dtype=float)
        if spec["shape"] == "urdf":
            return {"object": spec["urdf"], "xy": xy}
        shape = {"shape": spec["shape"], "size": np.asarray(spec["size"], dtype=float),
                 "mass": float(spec["mass"]), "lying": bool(spec["lying"]),
                 "friction": float(spec.get("friction", 0.6))}
        return {"object": name, "xy": xy, "shape": shape}
    base = demo.get("name") or "demo"
    out = [one(demo["object"], demo["start"], f"{base}_object")]
    out += [one(it["object"], it["start"], f"{base}_scene{i}")
            for i, it in enumerate(demo.get("scene") or [])]
    return out
