"""Bus payloads as JSON records and back, losslessly, for a recording's per-key channels.

A recording keeps every bus message on a JSON channel so that any MCAP or Foxglove tool
can read it, and so that ``scaffold replay`` can publish the sensor streams again exactly.
Small arrays (joint vectors, wrenches) stay plain JSON lists, which Foxglove can plot; an
array of more than ``SMALL`` elements (a range image) is a ``{"$array": {dtype, shape,
base64}}`` object, which keeps its bytes exact. Non-finite numbers become null (JSON has
none); on the way back the declared schema gives each list its dtype and null is NaN again.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np

from services.contracts.keys import Field, Schema

SMALL = 64
ARRAY_TAG = "$array"


def _finite_list(a: np.ndarray) -> list:
    out = a.tolist()
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        return _nulls(out)
    return out


def _nulls(v: Any) -> Any:
    if isinstance(v, list):
        return [_nulls(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_record(obj: Any) -> Any:
    """A decoded payload as JSON-able values (see the module docstring)."""
    if isinstance(obj, np.ndarray):
        if obj.size <= SMALL and obj.dtype.kind in "fiub":
            return _finite_list(obj)
        return {ARRAY_TAG: {"dtype": obj.dtype.str, "shape": list(obj.shape),
                            "base64": base64.b64encode(np.ascontiguousarray(obj)).decode()}}
    if isinstance(obj, dict):
        return {str(k): to_record(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_record(v) for v in obj]
    if isinstance(obj, np.generic):
        return to_record(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, bytes):
        return {"$bytes": base64.b64encode(obj).decode()}
    return obj


def _array(tagged: dict) -> np.ndarray:
    spec = tagged[ARRAY_TAG]
    raw = base64.b64decode(spec["base64"])
    return np.frombuffer(raw, dtype=np.dtype(spec["dtype"])).reshape(spec["shape"]).copy()


def _field_value(f: Field, v: Any) -> Any:
    if isinstance(v, dict) and ARRAY_TAG in v:
        return _array(v)
    if f.kind == "array" and isinstance(v, list):
        dtype = np.dtype(f.dtypes[0]) if f.dtypes else None
        if dtype is not None and dtype.kind == "f":
            v = _nan(v)
        return np.asarray(v, dtype=dtype)
    if f.kind == "float" and v is None:
        return math.nan
    if f.kind == "list" and f.item is not None and isinstance(v, list):
        return [from_record(x, f.item) for x in v]
    if f.kind == "map" and f.item is not None and isinstance(v, dict):
        return from_record(v, f.item)
    return from_record(v)


def _nan(v: Any) -> Any:
    if isinstance(v, list):
        return [_nan(x) for x in v]
    return math.nan if v is None else v


def from_record(rec: Any, schema: Schema | None = None) -> Any:
    """The payload a record was made from: tagged arrays exact, lists typed by ``schema``."""
    if isinstance(rec, dict):
        if ARRAY_TAG in rec:
            return _array(rec)
        if "$bytes" in rec and len(rec) == 1:
            return base64.b64decode(rec["$bytes"])
        fields = {f.name: f for f in schema.fields} if schema is not None else {}
        return {k: (_field_value(fields[k], v) if k in fields else from_record(v))
                for k, v in rec.items()}
    if isinstance(rec, list):
        return [from_record(v) for v in rec]
    return rec


_JSON_TYPE = {"float": "number", "int": "integer", "bool": "boolean", "str": "string"}
_TAGGED = {"type": "object", "properties": {ARRAY_TAG: {
    "type": "object", "properties": {"dtype": {"type": "string"},
                                     "shape": {"type": "array", "items": {"type": "integer"}},
                                     "base64": {"type": "string"}}}}}


def _field_schema(f: Field) -> dict:
    doc = {"description": f.doc} if f.doc else {}
    if f.kind in _JSON_TYPE:
        t = _JSON_TYPE[f.kind]
        return {"type": [t, "null"] if t == "number" else t, **doc}
    if f.kind == "array":
        return {"anyOf": [{"type": "array"}, _TAGGED], **doc}
    if f.kind == "list":
        items = json_schema(f.item) if f.item is not None else {}
        return {"type": "array", "items": items, **doc}
    if f.kind == "map":
        return json_schema(f.item) if f.item is not None else {"type": "object", **doc}
    return doc


def json_schema(schema: Schema | None, title: str = "") -> dict:
    """The JSON Schema of a declared message schema's records (any object without one)."""
    if schema is None:
        return {"type": "object", "title": title or "scaffold.any"}
    return {
        "title": title or schema.name,
        "type": "object",
        "properties": {f.name: _field_schema(f) for f in schema.fields},
        "required": [f.name for f in schema.fields if f.required],
    }
