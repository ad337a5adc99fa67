import struct

import msgpack
import numpy as np
import pytest

from services.common.codec import ARRAY_EXT, decode, encode, to_jsonable
from services.common.errors import CodecError


def test_roundtrip_nested_with_arrays() -> None:
    msg = {
        "tick": 7,
        "q": np.arange(23, dtype=np.float64),
        "img": np.zeros((144, 176), np.float32),
        "amp": np.ones((144, 176), np.uint16),
        "mask": np.array([True, False]),
        "list": [1, 2.5, "x", None, {"a": np.int64(3)}],
        "tup": (1, 2),
    }
    out = decode(encode(msg))
    assert out["tick"] == 7
    np.testing.assert_array_equal(out["q"], msg["q"])
    assert out["img"].dtype == np.float32 and out["img"].shape == (144, 176)
    assert out["amp"].dtype == np.uint16
    assert out["mask"].dtype == bool
    assert out["list"][4]["a"] == 3 and out["tup"] == [1, 2]


def test_arrays_are_raw_bytes_not_lists() -> None:
    img = np.random.default_rng(0).random((144, 176)).astype(np.float32)
    data = encode({"range": img})
    # raw bytes plus a small header; a list encoding would be ~5 bytes per float
    assert len(data) < img.nbytes + 64


def test_non_contiguous_array_roundtrip() -> None:
    a = np.arange(24, dtype=np.float64).reshape(4, 6)[:, ::2]
    np.testing.assert_array_equal(decode(encode(a)), a)


@pytest.mark.parametrize(
    "data",
    [b"", b"\xc1", b"\x92\x01", b"\xff\xff\xff", b"\x81\xa1a"],
)
def test_garbage_raises_codec_error(data: bytes) -> None:
    with pytest.raises(CodecError):
        decode(data)


def _ext(dtype: str, shape: list[int], raw: bytes) -> bytes:
    dt = dtype.encode()
    body = struct.pack(f"<B{len(dt)}sB{len(shape)}Q", len(dt), dt, len(shape), *shape) + raw
    return msgpack.packb(msgpack.ExtType(ARRAY_EXT, body))


def test_array_size_mismatch_rejected() -> None:
    with pytest.raises(CodecError, match="needs 24 bytes"):
        decode(_ext("<f8", [3], b"\x00" * 16))


def test_array_bad_dtype_and_shape_rejected() -> None:
    with pytest.raises(CodecError, match="dtype"):
        decode(_ext("|O", [1], b"\x00" * 8))
    with pytest.raises(CodecError, match="dimensions"):
        decode(_ext("<f8", [1] * 9, b"\x00" * 8))
    with pytest.raises(CodecError, match="corrupt|dtype"):
        decode(msgpack.packb(msgpack.ExtType(ARRAY_EXT, b"\x05<f")))
    with pytest.raises(CodecError, match="extension"):
        decode(msgpack.packb(msgpack.ExtType(9, b"x")))


def test_encode_rejects_objects_and_pickle_free() -> None:
    with pytest.raises(CodecError):
        encode({"x": object()})
    with pytest.raises(CodecError):
        encode(np.array([object()]))


def test_to_jsonable() -> None:
    assert to_jsonable({"a": np.arange(3), "b": (np.float32(1.5),)}) == {"a": [0, 1, 2], "b": [1.5]}


def test_truncated_header_rejected() -> None:
    body = b"\x03<f8\x02" + b"\x00" * 4  # claims 2 dims, carries half of one
    with pytest.raises(CodecError, match="corrupt"):
        decode(msgpack.packb(msgpack.ExtType(ARRAY_EXT, body)))


def test_encoding_is_standard_msgpack() -> None:
    """Any msgpack client can read the map; arrays are ext type 1."""
    data = encode({"a": np.arange(3.0), "b": [1, {"c": np.zeros(2, np.uint8)}], "d": "x"})
    plain = msgpack.unpackb(data, raw=False)
    assert isinstance(plain["a"], msgpack.ExtType) and plain["a"].code == ARRAY_EXT
    assert plain["d"] == "x" and plain["b"][0] == 1
