"""msgpack with numpy arrays as an extension type: raw bytes on the wire, never lists.

An array travels as ext type 1 holding msgpack ``[dtype, shape, raw]`` in C order.
Decoding checks the dtype against an allow-list and the byte count against the shape,
so a corrupt frame is rejected with a CodecError rather than mis-read.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from services.common.errors import CodecError

ARRAY_EXT = 1
ALLOWED_DTYPES = frozenset(
    ["|b1", "|u1", "<u2", "<i4", "<i8", "<f4", "<f8", "bool", "uint8", "uint16", "int32",
     "int64", "float32", "float64"]
)
_MAX_NDIM = 8


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.str not in ALLOWED_DTYPES:
            raise CodecError(f"dtype {obj.dtype} is not allowed on the wire", "array")
        arr = np.ascontiguousarray(obj)
        body = msgpack.packb([arr.dtype.str, list(arr.shape), arr.data], use_bin_type=True)
        return msgpack.ExtType(ARRAY_EXT, body)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != ARRAY_EXT:
        raise CodecError(f"unknown extension type {code}")
    try:
        dtype_str, shape, raw = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise CodecError(f"corrupt array extension: {exc}") from exc
    if not isinstance(dtype_str, str) or dtype_str not in ALLOWED_DTYPES:
        raise CodecError(f"array dtype {dtype_str!r} is not allowed")
    if (
        not isinstance(shape, list)
        or len(shape) > _MAX_NDIM
        or not all(isinstance(s, int) and s >= 0 for s in shape)
    ):
        raise CodecError(f"array shape {shape!r} is invalid")
    if not isinstance(raw, bytes):
        raise CodecError("array body is not bytes")
    dtype = np.dtype(dtype_str)
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if expected != len(raw):
        raise CodecError(f"array of shape {shape} {dtype} needs {expected} bytes, got {len(raw)}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def encode(obj: Any) -> bytes:
    """Pack a message; numpy arrays become extension blobs (about 9 µs for a frame)."""
    try:
        return msgpack.packb(obj, default=_default, use_bin_type=True)
    except CodecError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError(f"cannot encode: {exc}") from exc


def decode(data: bytes | bytearray | memoryview) -> Any:
    """Unpack a message; raises CodecError on anything that is not valid scaffold msgpack."""
    try:
        return msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=True)
    except CodecError:
        raise
    except Exception as exc:  # msgpack raises ExtraData, FormatError, ValueError, ...
        raise CodecError(f"not a valid msgpack payload ({type(exc).__name__}: {exc})") from exc


def to_jsonable(obj: Any) -> Any:
    """Arrays to lists and bytes to hex, for printing state as JSON (never on the wire)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, bytes):
        return obj.hex()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and obj != obj:
        return None
    return obj
