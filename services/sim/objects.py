"""The bundled object catalog and resolving an object argument (name or URDF path)."""

from __future__ import annotations

import hashlib
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from services.common.errors import BadRequest, Impossible
from services.common.physics import Physics
from services.contracts.demo import check_shape
from services.sim.assets.make_objects import SETS, SHAPE_FRICTION, primitive

OBJECTS_DIR = Path(__file__).with_name("assets") / "objects"
SET_NAMES = ("training", "novel", "shape")


def body_aabb(phys: Physics, uid: int, links: Iterable[int] | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners of the box around a body's links (all of them by default, the base
    included): one place for placing, framing and following a whole object."""
    ids = range(-1, phys.getNumJoints(uid)) if links is None else links
    boxes = np.array([phys.getAABB(uid, i) for i in ids])  # (k, 2, 3)
    return boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)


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
    if path.suffix == ".urdf" and not path.exists():
        raise Impossible(f"URDF file {path} does not exist", "object")
    if path.suffix == ".urdf" and not path.is_file():
        raise Impossible(f"{path} is not a file", "object")
    if path.suffix != ".urdf" or not path.is_file():
        names = ", ".join(o["name"] for o in catalog())
        raise Impossible(f"{obj!r} is neither a bundled object ({names}) nor a URDF file",
                         "object")
    return path.stem, path.resolve()


def _mesh_file(urdf: Path, filename: str) -> Path:
    """Where a mesh reference points, as pybullet looks first: beside the URDF."""
    for prefix in ("package://", "file://"):
        if filename.startswith(prefix):
            filename = filename[len(prefix):]
    mesh = Path(filename).expanduser()
    return mesh if mesh.is_absolute() else urdf.parent / mesh


def urdf_problem(path: Path) -> str | None:
    """Why a URDF will not load, in words (None: nothing found to blame).

    pybullet only raises "Cannot load URDF file." (its details go to the C stdout), so the
    sim asks this after a failed load to tell the user what to fix: unreadable, not XML
    (with the line), not a <robot>, or a mesh file that is not there.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        return f"malformed XML ({exc})"
    except OSError as exc:
        return f"cannot read it ({exc.strerror or exc})"
    if root.tag != "robot":
        return f"the root element is <{root.tag}>, not <robot>"
    links = list(root.iter("link"))
    if not links:
        return "it has no <link>"
    missing = []
    for link in links:
        for part in ("visual", "collision"):
            for mesh in link.findall(f"{part}/geometry/mesh"):
                fn = str(mesh.get("filename", ""))
                if not fn:
                    missing.append(f"a {part} mesh of link {link.get('name')!r} names no file")
                elif not _mesh_file(path, fn).is_file():
                    missing.append(f"mesh {fn!r} ({part} of link {link.get('name')!r}) not "
                                   f"found at {_mesh_file(path, fn)}")
    return "; ".join(missing) or None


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
