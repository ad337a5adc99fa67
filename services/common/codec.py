"""msgpack with numpy arrays as an extension type: raw bytes on the wire, never lists.

An array travels as ext type 1: a small binary header (dtype string, ndim, shape as
uint64) then the raw C-order bytes. Decoding checks the dtype against an allow-list and the
byte count against the shape, so a corrupt frame is rejected with a CodecError rather than
mis-read.

Decoding is msgspec's, whose extension hook gets a memoryview into the payload, so each
array is a read-only view of the received buffer, never a copy (it keeps the whole buffer
alive while it lives; a consumer that must write copies first). msgpack-python,
which hands extension bodies over as ``bytes`` (one copy per array), stays the reference:
whatever msgspec refuses, or reads differently (a map key that is not str or bytes, the
timestamp extension, nesting msgpack-python would refuse), is decoded by msgpack-python
instead, so results and errors are exactly msgpack-python's.

Encoding writes each array's ext32 header itself and hands the array to one final join,
so its bytes are copied once; tests/data/wire holds payloads whose bytes must not change.
"""

from __future__ import annotations

import struct
import sys
from collections.abc import Callable
from datetime import datetime
from math import prod
from typing import Any

import msgpack
import msgspec
import numpy as np

from services.common.errors import CodecError

ARRAY_EXT = 1
_MAX_NDIM = 8
#: msgpack-python's unpacker refuses containers nested deeper than this
_MSGPACK_MAX_DEPTH = 1024


def _default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes | memoryview) -> Any:
    # fast path: a known (dtype, ndim) head and the exact byte count; anything else is
    # checked step by step below, which names what is wrong
    if code == ARRAY_EXT:
        known = _HEADS.get(bytes(data[:5]))
        if known is not None:
            dtype, dims, offset = known
            if len(data) >= offset:
                shape = dims.unpack_from(data, 5)
                if prod(shape) * dtype.itemsize == len(data) - offset:
                    return np.ndarray(shape, dtype, data, offset)  # read-only: see decode
    return _ext_checked(code, data)


def _ext_checked(code: int, data: bytes | memoryview) -> np.ndarray:
    if code != ARRAY_EXT:
        raise CodecError(f"unknown extension type {code}")
    try:
        n = data[0]
        name = bytes(data[1 : 1 + n])
        dtype = _DT_FROM.get(name)
        if dtype is None:
            raise CodecError(f"array dtype {name!r} is not allowed")
        ndim = data[1 + n]
        if ndim > _MAX_NDIM:
            raise CodecError(f"array has {ndim} dimensions (at most {_MAX_NDIM})")
        shape = _SHAPE[ndim].unpack_from(data, 1 + n)[1:]
    except (IndexError, struct.error) as exc:
        raise CodecError(f"corrupt array extension: {exc}") from exc
    offset = 2 + n + 8 * ndim
    count = 1
    for dim in shape:
        count *= dim
    if count * dtype.itemsize != len(data) - offset:
        raise CodecError(
            f"array of shape {list(shape)} {dtype} needs {count * dtype.itemsize} bytes,"
            f" got {len(data) - offset}"
        )
    arr = np.frombuffer(data, dtype=dtype, count=count, offset=offset).reshape(shape)
    if arr.flags.writeable:
        arr.flags.writeable = False
    return arr


class _HasArray(Exception):
    """Raised inside msgpack's default hook: this branch must be packed piecewise."""


def _no_arrays(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        raise _HasArray
    return _default(obj)


_SHAPE = [struct.Struct(f"<B{n}Q") for n in range(_MAX_NDIM + 1)]
_EXT32 = struct.Struct(">BIb")
_DT_PREFIX: dict[np.dtype, bytes] = {}
_DT_FROM: dict[bytes, np.dtype] = {}
#: header start (name length, name, ndim) -> (dtype, shape struct, data offset); every
#: allowed name is 3 characters, so the start is 5 bytes
_HEADS: dict[bytes, tuple[np.dtype, struct.Struct, int]] = {}
for _name in ("|b1", "|u1", "<u2", "<i4", "<i8", "<f4", "<f8"):
    _DT_PREFIX[np.dtype(_name)] = bytes((len(_name),)) + _name.encode()
    _DT_FROM[_name.encode()] = np.dtype(_name)
    for _ndim in range(_MAX_NDIM + 1):
        _HEADS[_DT_PREFIX[np.dtype(_name)] + bytes((_ndim,))] = (
            np.dtype(_name), struct.Struct(f"<{_ndim}Q"), 5 + 8 * _ndim)


def _ext_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    """msgpack's ext32 header, the dtype name and the shape: all an array sends but its data."""
    prefix = _DT_PREFIX.get(dtype)
    if prefix is None:
        raise CodecError(f"dtype {dtype} is not allowed on the wire", "array")
    ndim = len(shape)
    if ndim > _MAX_NDIM:
        raise CodecError(f"array has {ndim} dimensions (at most {_MAX_NDIM})", "array")
    dims = _SHAPE[ndim].pack(ndim, *shape)
    nbytes = prod(shape) * dtype.itemsize
    return _EXT32.pack(0xC9, len(prefix) + len(dims) + nbytes, ARRAY_EXT) + prefix + dims


def _ext_parts(arr: np.ndarray, parts: list) -> None:
    # the ext32 header by hand (msgpack's own would pick the smallest ext), then the array
    # itself: its bytes are copied once, by encode's final join. Headers repeat from one
    # message to the next (the same dtype and shape), so they are kept, a bounded number.
    key = (arr.dtype, arr.shape)
    head = _HEADER_CACHE.get(key)
    if head is None:
        head = _ext_header(arr.dtype, arr.shape)
        if len(_HEADER_CACHE) >= _HEADER_CACHE_MAX:
            _HEADER_CACHE.clear()
        _HEADER_CACHE[key] = head
    if not arr.flags.c_contiguous:
        arr = np.ascontiguousarray(arr)
    parts.append(head)
    parts.append(arr)


_HEADER_CACHE: dict[tuple[np.dtype, tuple[int, ...]], bytes] = {}
_HEADER_CACHE_MAX = 4096


def _encode_into(obj: Any, parts: list, pack: Callable[[Any], bytes]) -> None:
    if isinstance(obj, np.ndarray):
        _ext_parts(obj, parts)
        return
    if isinstance(obj, dict):
        n = len(obj)
        parts.append(
            bytes((0x80 | n,)) if n < 16 else struct.pack(">BH", 0xDE, n) if n < 65536
            else struct.pack(">BI", 0xDF, n)
        )
        for k, v in obj.items():
            parts.append(pack(k))
            _encode_into(v, parts, pack)
        return
    try:
        parts.append(pack(obj))
    except _HasArray:
        if not isinstance(obj, (list, tuple)):
            raise
        n = len(obj)
        parts.append(
            bytes((0x90 | n,)) if n < 16 else struct.pack(">BH", 0xDC, n) if n < 65536
            else struct.pack(">BI", 0xDD, n)
        )
        for v in obj:
            _encode_into(v, parts, pack)


def encode(obj: Any) -> bytes:
    """Pack a message; numpy arrays become extension blobs, their bytes copied once."""
    parts: list = []
    # one Packer per message, not one per leaf as packb would, with a small buffer (its
    # default 256 KiB is mapped and unmapped on each call); never shared across threads
    pack = msgpack.Packer(default=_no_arrays, use_bin_type=True, buf_size=1024).pack
    try:
        _encode_into(obj, parts, pack)
    except CodecError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise CodecError(f"cannot encode: {exc}") from exc
    return b"".join(parts)


_DECODER = msgspec.msgpack.Decoder(ext_hook=_ext_hook)
_KEY_TYPES = frozenset((str, bytes))
_NESTED = frozenset((dict, list))
_LEAVES = frozenset((str, bytes, int, float, bool, type(None), np.ndarray))

def _msgpack_reads_the_same(obj: Any) -> bool:
    """True unless msgspec's result holds what msgpack-python would not give back.

    That is a map key other than str or bytes (msgpack-python's strict_map_key refuses it)
    or a datetime (msgspec's reading of the timestamp extension, which msgpack-python gives
    as ``msgpack.Timestamp``). Arrays are leaves: nothing to look into.
    """
    stack = [obj]
    while stack:
        o = stack.pop()
        if type(o) is dict:
            if not _KEY_TYPES.issuperset(map(type, o)):
                return False
            values = o.values()
        elif type(o) is list:
            values = o
        else:
            if type(o) is datetime:
                return False
            continue
        kinds = set(map(type, values))
        if kinds <= _LEAVES:
            continue
        if datetime in kinds:
            return False
        if not kinds.isdisjoint(_NESTED):
            stack.extend(v for v in values if type(v) is dict or type(v) is list)
    return True


def _decode_msgpack(data: bytes | bytearray | memoryview) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=True)
    except CodecError:
        raise
    except Exception as exc:  # msgpack raises ExtraData, FormatError, ValueError, ...
        raise CodecError(f"not a valid msgpack payload ({type(exc).__name__}: {exc})") from exc


def decode(data: bytes | bytearray | memoryview) -> Any:
    """Unpack a message, arrays as read-only views of ``data`` (no copy).

    Raises CodecError on anything that is not valid scaffold msgpack, with msgpack-python's
    reading of it: msgspec answers only what msgpack-python would answer the same. Its
    nesting depth is bounded by the recursion limit, so with a limit over msgpack-python's
    depth every payload goes to msgpack-python.
    """
    if type(data) is not bytes:  # a bytearray or a writable view: arrays stay read-only
        data = memoryview(data).toreadonly()
    if sys.getrecursionlimit() <= _MSGPACK_MAX_DEPTH:
        try:
            obj = _DECODER.decode(data)
        except Exception:  # refused, or too deep: msgpack-python says why
            pass
        else:
            if _msgpack_reads_the_same(obj):
                return obj
    return _decode_msgpack(data)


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
