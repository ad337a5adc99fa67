"""The decoder answers exactly as msgpack-python does (strict keys, depth, errors), and its
arrays are read-only views of the payload rather than copies."""

from __future__ import annotations

import sys
from typing import Any

import msgpack
import numpy as np
import pytest

from services.common import codec
from services.common.codec import ARRAY_EXT, decode, encode
from services.common.errors import CodecError


def _reference(data: bytes) -> tuple[str, Any]:
    """msgpack-python's reading, as the codec wrapped it before msgspec."""
    try:
        return "ok", codec._decode_msgpack(data)
    except CodecError as exc:
        return "error", str(exc)


def _ours(data: bytes) -> tuple[str, Any]:
    try:
        return "ok", decode(data)
    except CodecError as exc:
        return "error", str(exc)


def _deep(n: int) -> bytes:
    return b"\x91" * n + b"\xc0"


ARR = encode(np.arange(3.0))
CASES = {
    "int key": msgpack.packb({1: 2}),
    "nested int key": msgpack.packb({"a": [1, {"b": {3: 4}}]}),
    "none key in a list": b"\x92\x01\x81\xc0\x01",
    "float key": b"\x81\xcb" + b"\x00" * 8 + b"\x01",
    "list key": b"\x81\x91\x01\x01",
    "bytes key": msgpack.packb({b"x": 1, "y": 2}, use_bin_type=True),
    "timestamp": msgpack.packb(msgpack.Timestamp(1, 0)),
    "timestamp in a map": msgpack.packb({"t": msgpack.Timestamp(5, 7)}),
    "bad timestamp": b"\xc7\x03\xffxyz",  # ext -1 of 3 bytes
    "other extension": msgpack.packb(msgpack.ExtType(9, b"x")),
    "negative extension": b"\x92\x01\xd4\xfbx",  # [1, ext -5]
    "empty extension": msgpack.packb(msgpack.ExtType(ARRAY_EXT, b"")),
    "trailing bytes": ARR + b"\x00",
    "truncated array": ARR[:-3],
    "bad utf-8": b"\xa2\xff\xfe",
    "surrogate utf-8": b"\xa3\xed\xa0\x80",
    "huge list length": b"\xdd\xff\xff\xff\xff",
    "huge str length": b"\xdb\xff\xff\xff\xff",
    "reserved opcode": b"\x91\xc1",
    "duplicate keys": b"\x82\xa1a\x01\xa1a\x02",
    "uint64 max": b"\xcf" + b"\xff" * 8,
    "float32": b"\xca\x3f\xc0\x00\x00",
    "deep 900": _deep(900),
    "deep 1024": _deep(1024),
    "deep 1025": _deep(1025),
    "deep 5000": _deep(5000),
    "deep maps": b"\x81\xa1a" * 1500 + b"\xc0",
}


def _depth(obj: Any) -> int:
    """How deep a chain of one-element lists or maps goes (== on it would recurse)."""
    n = 0
    while isinstance(obj, (list, dict)):
        n += 1
        obj = next(iter(obj.values() if isinstance(obj, dict) else obj))
    return n


@pytest.mark.parametrize("name", sorted(CASES))
def test_decode_answers_as_msgpack_python(name: str) -> None:
    ours, ref = _ours(CASES[name]), _reference(CASES[name])
    if name.startswith("deep") and ours[0] == ref[0] == "ok":
        assert _depth(ours[1]) == _depth(ref[1])
    else:
        assert ours == ref


def test_strict_map_keys_and_depth_limits_hold() -> None:
    """The reference itself: the cases above are refused for the reasons named."""
    assert "int is not allowed for map key" in _ours(CASES["nested int key"])[1]
    assert _ours(CASES["deep 1024"])[0] == "ok"
    assert "StackError" in _ours(CASES["deep 1025"])[1]
    assert isinstance(decode(CASES["timestamp"]), msgpack.Timestamp)


def test_depth_limit_holds_with_a_raised_recursion_limit() -> None:
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(20000)
    try:
        assert _ours(_deep(1024))[0] == "ok"
        assert _ours(_deep(1025)) == _reference(_deep(1025))
        assert _ours(_deep(1025))[0] == "error"
    finally:
        sys.setrecursionlimit(old)


def test_decoded_arrays_are_read_only_views_of_the_payload() -> None:
    data = bytearray(encode({"range": np.zeros((4, 5), np.float32), "q": np.arange(3.0)}))
    msg = decode(data)
    r = msg["range"]
    assert not r.flags.writeable and not r.flags.owndata
    with pytest.raises(ValueError, match="read-only"):
        r += 1.0
    # the same memory as the payload, not a copy: a byte changed there shows in the array
    assert np.shares_memory(r, np.frombuffer(data, np.uint8))
    data[-1] = 0x40  # the last byte of q[2] = 2.0 (0x4000...) little-endian, high byte
    assert msg["q"][2] == 2.0
    data[-2] = 0x08
    assert msg["q"][2] != 2.0


def test_decoded_arrays_from_bytes_are_read_only() -> None:
    a = decode(encode([np.arange(6, dtype=np.int32).reshape(2, 3)]))[0]
    assert not a.flags.writeable
    b = a.copy()  # what a consumer that writes does
    b[0, 0] = 9
    assert b.flags.writeable and a[0, 0] == 0


@pytest.mark.parametrize("data", [encode({"a": np.arange(3.0)}), b"\x81\xa1a\x01"],
                         ids=["array", "scalar"])
def test_bytes_bytearray_and_memoryview_decode_alike(data: bytes) -> None:
    want = _reference(data)
    for view in (bytearray(data), memoryview(data)):
        got = decode(view)
        assert type(got) is dict and list(got) == list(want[1])
        for k in got:
            np.testing.assert_array_equal(got[k], want[1][k])


def test_refused_arrays_are_refused_every_time() -> None:
    """Headers are kept per (dtype, shape): a refused one is never kept as if it were good."""
    for _ in range(2):
        with pytest.raises(CodecError, match="dtype"):
            encode({"a": np.arange(3, dtype=">f8")})
        with pytest.raises(CodecError, match="dimensions"):
            encode({"a": np.zeros((1,) * 9)})


def test_kept_headers_are_bounded_and_right_for_every_shape() -> None:
    for n in range(codec._HEADER_CACHE_MAX + 50):
        data = encode(np.full(n % 7, n, np.int32).reshape(n % 7, 1) if n % 2 else np.zeros(n))
        assert len(codec._HEADER_CACHE) <= codec._HEADER_CACHE_MAX
        body = msgpack.unpackb(data).data  # the extension body, as msgpack-python reads it
        assert data[:6] == b"\xc9" + len(body).to_bytes(4, "big") + b"\x01"
        assert decode(data).shape == ((n % 7, 1) if n % 2 else (n,))
