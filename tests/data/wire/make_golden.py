"""Golden wire payloads: the messages the codec must keep reading and writing byte for byte.

``cases()`` builds each message deterministically; ``python tests/data/wire/make_golden.py``
writes ``<name>.msgpack`` next to this file with the codec as it is checked out. The files
were written by the codec before its decoder moved to msgspec, so
``tests/unit/test_codec_wire.py`` holds any later codec to the same bytes in both
directions. Regenerating them only makes sense for a deliberate change of the wire format.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
DTYPES = ("|b1", "|u1", "<u2", "<i4", "<i8", "<f4", "<f8")  # the codec's allow-list


def _edge(dt: np.dtype, n: int, rng: np.random.Generator) -> np.ndarray:
    """n values of dtype dt including its extremes (and nan, inf, -0.0 for floats)."""
    if dt.kind == "b":
        return rng.integers(0, 2, n).astype(bool)
    if dt.kind in "iu":
        info = np.iinfo(dt)
        body = rng.integers(info.min, info.max, n, dtype=dt, endpoint=True)
        body[:2] = (info.min, info.max)
        return body
    body = rng.standard_normal(n).astype(dt)
    body[:5] = (np.nan, np.inf, -np.inf, -0.0, np.finfo(dt).tiny)
    return body


def cases() -> dict[str, Any]:
    """Every golden message by name; the same values on every call."""
    rng = np.random.default_rng(20261222)
    h, w = 144, 176
    out: dict[str, Any] = {}
    out["robot_state"] = {
        "tick": 123456,
        "t": 123456 / 240.0,
        "q": rng.uniform(-2.0, 2.0, 23),
        "dq": rng.standard_normal(23) * 0.1,
        "wrench": np.array([0.1, -2.5, 9.81, 0.01, -0.02, 0.003]),
        "touch": np.array([0, 1, 0, 0, 1, 0], np.uint8),
    }
    out["robot_command"] = {"tick": 123456, "q": rng.uniform(-2.0, 2.0, 23),
                            "hand_max_force": 7.5, "idle": False}
    rng_img = (rng.random((h, w), dtype=np.float32) * 2.0).astype(np.float32)
    rng_img[:10, :10] = 0.0
    out["camera_frame"] = {
        "tick": 9000, "t": 37.5,
        "range": rng_img,
        "amplitude": rng.integers(0, 4000, (h, w), np.uint16),
        "fx": 150.2, "fy": 150.2, "cx": 87.5, "cy": 71.5, "held": True, "scene": 3,
        "extra": {np.dtype(d).name: _edge(np.dtype(d), 37, rng).reshape(37, 1)
                  for d in DTYPES},
    }
    out["every_dtype"] = {np.dtype(d).name: _edge(np.dtype(d), 20, rng) for d in DTYPES}
    out["nested"] = {
        "objects": [
            {"id": i, "box": {"center": rng.standard_normal(3), "size": rng.random(3)},
             "voxels": rng.integers(-100, 100, (5 + i, 3), np.int32), "label": f"obj{i}"}
            for i in range(3)
        ],
        "deep": [[[np.arange(4, dtype=np.int64)], {"x": [np.zeros((2, 2), np.float32)]}]],
        "mixed": [1, -1, 200, -200, 70000, -70000, 2**40, -(2**40), 2**64 - 1, -(2**63),
                  0.5, 1e300, True, False, None, "", "é" * 40, "x" * 300, b"\x00\xff",
                  b"b" * 300],
        "tuple": (1, 2.5, "three", np.arange(2, dtype=np.uint16)),
        "scalars": [np.float32(1.5), np.int64(-7), np.bool_(True), np.uint8(200)],
        "wide_map": {f"k{i:02d}": (np.full(2, i, np.float64) if i % 5 == 0 else i)
                     for i in range(20)},
        "long_list": [np.full(1, i, np.int32) if i % 7 == 0 else i for i in range(40)],
        "bytes_key": {b"raw": 1, "text": 2},
        "non_contiguous": np.arange(24, dtype=np.float64).reshape(4, 6)[:, ::2],
        "fortran": np.asfortranarray(np.arange(12, dtype=np.int32).reshape(3, 4)),
    }
    out["empty_arrays"] = {
        "f8_0": np.zeros(0), "f4_0x3": np.zeros((0, 3), np.float32),
        "u1_3x0": np.zeros((3, 0), np.uint8), "b1_0": np.zeros(0, bool),
        "i8_2x0x2": np.zeros((2, 0, 2), np.int64), "in_list": [np.zeros(0, np.uint16)],
        "map": {}, "list": [],
    }
    out["zero_d_arrays"] = {
        "f8": np.array(1.5), "f4": np.array(-2.25, np.float32), "i4": np.array(7, np.int32),
        "i8": np.array(-(2**40)), "u2": np.array(65535, np.uint16), "u1": np.array(3, np.uint8),
        "b1": np.array(True),
    }
    out["max_ndim"] = {"a": np.arange(256, dtype=np.uint8).reshape((2,) * 8)}
    out["top_level_array"] = np.arange(6, dtype=np.float32).reshape(2, 3)
    out["top_level_list"] = [np.arange(3, dtype=np.int64), {"a": 1}]
    return out


def main() -> int:
    sys.path.insert(0, str(HERE.parents[2]))
    from services.common.codec import encode

    for name, msg in cases().items():
        (HERE / f"{name}.msgpack").write_bytes(encode(msg))
        print(name, len(encode(msg)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
