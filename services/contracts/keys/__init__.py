"""Key declarations and their message schemas: one place, versioned, checked where payloads
enter a service.

Each service's keys live in its own module here (``keys.sim``, ``keys.perception``...)
and register themselves in ``KEYS`` so the README key table and the malformed-payload
tests are generated from the same source the services validate with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.common.errors import BadRequest

_KINDS = ("float", "int", "bool", "str", "array", "map", "list", "any")
_DTYPE_FOR = {"float": np.float64, "int": np.int64}
Bounds = tuple[float, float] | tuple[tuple[float, float], ...]


def _fmt(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Field:
    """One field of a message; ``shape`` uses None for any length."""

    name: str
    kind: str
    required: bool = True
    default: Any = None
    dtype: tuple[str, ...] | str | None = None
    shape: tuple[int | None, ...] | None = None
    finite: bool = False
    min: float | None = None
    max: float | None = None
    choices: tuple[Any, ...] | None = None
    item: Schema | None = None
    doc: str = ""
    max_rows: int | None = None  # an array's first dimension at most this (a size limit)
    #: every value within (lo, hi), or for an array one (lo, hi) per last-axis column;
    #: implies finite (a range check of what a sensor or the arm can physically produce)
    bounds: Bounds | None = None

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"field {self.name}: kind {self.kind!r} not in {_KINDS}")
        if self.bounds is not None:
            lo, hi = self._limits()
            per_column = lo.ndim == 1
            if per_column and (self.kind != "array" or not self.shape
                               or self.shape[-1] != len(lo)):
                raise ValueError(f"field {self.name}: per-column bounds need an array whose "
                                 f"last dimension is {len(lo)}")
            if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (lo <= hi).all()):
                raise ValueError(f"field {self.name}: bounds must be finite with lo <= hi")

    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) as arrays: scalars for one range, (C,) for per-column bounds."""
        b = np.asarray(self.bounds, dtype=np.float64)
        if b.shape == (2,):
            return b[0], b[1]
        if b.ndim != 2 or b.shape[1] != 2:
            raise ValueError(f"field {self.name}: bounds must be (lo, hi) or ((lo, hi), ...)")
        return b[:, 0], b[:, 1]

    @property
    def dtypes(self) -> tuple[str, ...]:
        if self.dtype is None:
            return ()
        return (self.dtype,) if isinstance(self.dtype, str) else tuple(self.dtype)

    def describe(self) -> str:
        if self.kind == "array":
            dims = ["N" if s is None else str(s) for s in self.shape or ()]
            if dims and self.max_rows is not None:
                dims[0] = f"N<={self.max_rows}"
            shape = "" if self.shape is None else "[" + ",".join(dims) + "]"
            text = f"{self.name}:{'|'.join(self.dtypes) or 'array'}{shape}"
        else:
            text = f"{self.name}:{self.kind}"
        if not self.required:
            text += "?"
        if self.bounds is not None:
            lo, hi = self._limits()
            if lo.ndim == 0:
                text += f" in [{_fmt(lo)},{_fmt(hi)}]"
            elif len(lo) <= 3:
                text += " in " + "x".join(f"[{_fmt(a)},{_fmt(b)}]" for a, b in zip(lo, hi,
                                                                                  strict=True))
            else:
                text += f" per-column bounds within [{_fmt(lo.min())},{_fmt(hi.max())}]"
        return text

    def check(self, value: Any, path: str) -> Any:
        """Return the value, coerced where harmless (int for float, list for array)."""
        kind = self.kind
        if kind == "any":
            return value
        if kind == "float":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise BadRequest(f"expected a number, got {type(value).__name__}", path)
            value = float(value)
            if (self.finite or self.bounds is not None) and not math.isfinite(value):
                raise BadRequest("must be finite", path)
        elif kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise BadRequest(f"expected an integer, got {type(value).__name__}", path)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise BadRequest(f"expected true/false, got {type(value).__name__}", path)
        elif kind == "str":
            if not isinstance(value, str):
                raise BadRequest(f"expected a string, got {type(value).__name__}", path)
        elif kind == "map":
            if not isinstance(value, dict):
                raise BadRequest(f"expected a map, got {type(value).__name__}", path)
            if self.item is not None:
                value = self.item.validate(value, prefix=path + ".")
        elif kind == "list":
            if not isinstance(value, list):
                raise BadRequest(f"expected a list, got {type(value).__name__}", path)
            if self.item is not None:
                value = [self.item.validate(v, prefix=f"{path}[{i}].") for i, v in enumerate(value)]
        elif kind == "array":
            value = self._check_array(value, path)
        if self.choices is not None and value not in self.choices:
            raise BadRequest(f"must be one of {list(self.choices)}, got {value!r}", path)
        if kind in ("float", "int"):
            if self.min is not None and value < self.min:
                raise BadRequest(f"must be >= {self.min}, got {value}", path)
            if self.max is not None and value > self.max:
                raise BadRequest(f"must be <= {self.max}, got {value}", path)
            if self.bounds is not None:
                lo, hi = self._limits()
                if not lo <= value <= hi:
                    raise BadRequest(f"{value:g} outside [{_fmt(lo)}, {_fmt(hi)}]", path)
        return value

    def _check_array(self, value: Any, path: str) -> np.ndarray:
        dtypes = self.dtypes
        if isinstance(value, list):
            # Friendly to plain clients (CLI, JSON tools); the wire format is still raw bytes.
            try:
                value = np.asarray(value, dtype=dtypes[0] if dtypes else np.float64)
            except (TypeError, ValueError) as exc:
                raise BadRequest(f"not a numeric array: {exc}", path) from exc
        if not isinstance(value, np.ndarray):
            raise BadRequest(f"expected an array, got {type(value).__name__}", path)
        if dtypes and value.dtype.name not in dtypes:
            if value.dtype.kind in "iuf" and np.dtype(dtypes[0]).kind == "f":
                value = value.astype(dtypes[0])
            else:
                raise BadRequest(f"dtype {value.dtype.name} not in {list(dtypes)}", path)
        if self.max_rows is not None and value.ndim and value.shape[0] > self.max_rows:
            raise BadRequest(f"{value.shape[0]} rows, more than the limit of {self.max_rows}",
                             path)
        if self.shape is not None:
            pairs = zip(value.shape, self.shape, strict=False)
            if value.ndim != len(self.shape) or any(w is not None and g != w for g, w in pairs):
                want = tuple("N" if s is None else s for s in self.shape)
                raise BadRequest(f"shape {value.shape} does not match {want}", path)
        numeric = value.dtype.kind in "iuf"
        if ((self.finite or self.bounds is not None) and value.dtype.kind == "f"
                and not np.isfinite(value).all()):
            raise BadRequest("contains NaN or infinity", path)
        if self.bounds is not None and numeric and value.size:
            self._check_bounds(value, path)
        return value

    def _check_bounds(self, value: np.ndarray, path: str) -> None:
        """One vectorised comparison; the message names the first value out of range."""
        lo, hi = self._limits()
        bad = (value < lo) | (value > hi)
        if not bad.any():
            return
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        col = where[-1] if lo.ndim == 1 else None
        a, b = (lo, hi) if col is None else (lo[col], hi[col])
        raise BadRequest(f"{np.count_nonzero(bad)} value(s) out of range, first "
                         f"[{', '.join(map(str, where))}] = {value[where]:g} outside "
                         f"[{_fmt(a)}, {_fmt(b)}]", path)


@dataclass(frozen=True)
class Schema:
    """A msgpack map's expected fields; validate() fills defaults and names the bad field."""

    name: str
    fields: tuple[Field, ...] = ()
    version: int = 1
    doc: str = ""
    allow_extra: bool = False

    def __init__(
        self,
        name: str,
        fields: list[Field] | tuple[Field, ...] = (),
        version: int = 1,
        doc: str = "",
        allow_extra: bool = False,
    ) -> None:
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "fields", tuple(fields))
        object.__setattr__(self, "version", version)
        object.__setattr__(self, "doc", doc)
        object.__setattr__(self, "allow_extra", allow_extra)

    def validate(self, msg: Any, prefix: str = "") -> dict:
        if msg is None:
            msg = {}
        if not isinstance(msg, dict):
            where = prefix.rstrip(".") or "payload"
            raise BadRequest(f"expected a map, got {type(msg).__name__}", where)
        out: dict = {}
        for f in self.fields:
            path = prefix + f.name
            if f.name in msg and msg[f.name] is not None:
                out[f.name] = f.check(msg[f.name], path)
            elif f.required:
                raise BadRequest("missing required field", path)
            else:
                out[f.name] = f.default
        if not self.allow_extra:
            known = {f.name for f in self.fields}
            extra = sorted(str(k) for k in msg if k not in known)
            if extra:
                raise BadRequest(f"unknown field (known: {sorted(known)})", prefix + extra[0])
        else:
            for k, v in msg.items():
                out.setdefault(k, v)
        return out

    def describe(self) -> str:
        return ", ".join(f.describe() for f in self.fields) or "{}"


EMPTY = Schema("empty", [], doc="no fields")


@dataclass(frozen=True)
class KeyDoc:
    """One key of the key space, for the README table and the malformed-payload test."""

    service: str
    path: str
    kind: str  # "pub" | "sub" | "query"
    schema_in: Schema | None = None
    schema_out: Schema | None = None
    doc: str = ""
    extra: dict = field(default_factory=dict)


KEYS: list[KeyDoc] = []


def register(*docs: KeyDoc) -> None:
    """Add keys to the registry (idempotent per service/path/kind)."""
    have = {(d.service, d.path, d.kind) for d in KEYS}
    for d in docs:
        if (d.service, d.path, d.kind) not in have:
            KEYS.append(d)


def all_keys() -> list[KeyDoc]:
    """Import every service's schema module, then return the registry."""
    import importlib

    for mod in ("common", "sim", "perception", "force_control", "affordance", "imitation"):
        try:
            importlib.import_module(f"services.contracts.keys.{mod}")
        except ModuleNotFoundError as exc:
            if exc.name != f"services.contracts.keys.{mod}":
                raise
    return list(KEYS)
