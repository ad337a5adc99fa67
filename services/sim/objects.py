"""The bundled object catalog and resolving an object argument (name or URDF path)."""

from __future__ import annotations

import hashlib
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from services.common.demo import check_shape
from services.common.errors import BadRequest, Impossible
from services.sim.assets.make_objects import SETS, SHAPE_FRICTION, primitive

OBJECTS_DIR = Path(__file__).with_name("assets") / "objects"
SET_NAMES = ("training", "novel", "shape")


def handled(path: Path) -> bool:
    """True if the URDF has a link whose name starts with `handle` (ground-truth handle)."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        return False
    return any(str(link.get("name", "")).startswith("handle") for link in root.iter("link"))


def object_set(name: str) -> str:
    """training | novel (handled objects of the two stages) | shape (plain primitives)."""
    return SETS.get(name, "shape")


def catalog() -> list[dict]:
    """[{name, path, handled, set}] of the bundled objects, sorted by name."""
    return [
        {"name": p.stem, "path": str(p), "handled": handled(p), "set": object_set(p.stem)}
        for p in sorted(OBJECTS_DIR.glob("*.urdf"))
    ]


def resolve(obj: str) -> tuple[str, Path]:
    """(name, path) for a bundled name or a URDF path; Impossible naming `object` otherwise."""
    if not obj:
        raise Impossible("empty object name", "object")
    bundled = OBJECTS_DIR / f"{obj}.urdf"
    if "/" not in obj and not obj.endswith(".urdf") and bundled.is_file():
        return obj, bundled
    path = Path(obj).expanduser()
    if path.suffix != ".urdf" or not path.is_file():
        names = ", ".join(o["name"] for o in catalog())
        raise Impossible(f"{obj!r} is neither a bundled object ({names}) nor a URDF file",
                         "object")
    return path.stem, path.resolve()


def write_shape(spec: dict, name: str, out_dir: Path) -> tuple[str, Path]:
    """Write the URDF of a shape spec {shape, size, mass, lying, friction}; (name, path).

    The file name carries a hash of the spec, so two shapes under one name never share a
    file (a URDF already loaded is never rewritten under pybullet's feet).
    """
    if spec.get("shape") not in ("sphere", "cylinder", "box"):
        raise BadRequest("must be sphere, cylinder or box", "shape.shape")
    spec = check_shape(spec, "shape")
    mass = float(spec.get("mass") or 0.1)
    lying = bool(spec.get("lying"))
    friction = float(spec.get("friction") or SHAPE_FRICTION)
    size = tuple(float(v) for v in spec["size"])
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", name or spec["shape"])[:60] or spec["shape"]
    text = primitive(safe, spec["shape"], size, mass, lying, friction=friction)
    digest = hashlib.sha1(text.encode()).hexdigest()[:10]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{safe}_{digest}.urdf"
    if not path.is_file():
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return name or spec["shape"], path
