"""The wire format does not change: golden payloads written by an earlier codec decode to
the same values, and encoding the same messages gives the same bytes."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from services.common.codec import ARRAY_EXT, decode, encode

WIRE = Path(__file__).resolve().parents[1] / "data" / "wire"
_spec = importlib.util.spec_from_file_location("make_golden", WIRE / "make_golden.py")
golden = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(golden)
CASES = golden.cases()


def _expected(obj: Any) -> Any:
    """What a message reads back as: tuples as lists, numpy scalars as Python ones."""
    if isinstance(obj, dict):
        return {k: _expected(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_expected(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _same(got: Any, want: Any, path: str = "") -> None:
    """Equal values and types; arrays by dtype, shape and exact bytes (nan, -0.0)."""
    assert type(got) is type(want), f"{path}: {type(got).__name__} != {type(want).__name__}"
    if isinstance(want, np.ndarray):
        assert got.dtype == want.dtype and got.shape == want.shape, path
        assert got.tobytes() == want.tobytes(), path
    elif isinstance(want, dict):
        assert list(got) == list(want), path
        for k in want:
            _same(got[k], want[k], f"{path}/{k!r}")
    elif isinstance(want, list):
        assert len(got) == len(want), path
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            _same(g, w, f"{path}[{i}]")
    else:
        assert got == want, path


def test_every_golden_file_has_a_case() -> None:
    assert sorted(p.stem for p in WIRE.glob("*.msgpack")) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_golden_payload_decodes_to_its_message(name: str) -> None:
    _same(decode((WIRE / f"{name}.msgpack").read_bytes()), _expected(CASES[name]))


@pytest.mark.parametrize("name", sorted(CASES))
def test_encoder_writes_the_golden_bytes(name: str) -> None:
    assert encode(CASES[name]) == (WIRE / f"{name}.msgpack").read_bytes()


def test_golden_files_are_plain_msgpack_with_array_extensions() -> None:
    """Read by msgpack-python itself, every array is ext type 1 (not the codec's own view)."""
    plain = msgpack.unpackb((WIRE / "camera_frame.msgpack").read_bytes(), raw=False)
    assert isinstance(plain["range"], msgpack.ExtType) and plain["range"].code == ARRAY_EXT
    assert plain["tick"] == 9000 and plain["held"] is True
