"""The bundled object catalog and resolving an object argument (name or URDF path)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from services.common.errors import Impossible
from services.sim.assets.make_objects import SETS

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
