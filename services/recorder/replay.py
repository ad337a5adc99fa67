"""A recording's sensor streams back onto the bus, at recorded sim time, with no sim.

``scaffold replay FILE.mcap`` publishes ``sim/camera/range`` and ``sim/robot/state`` (or
the keys asked for) as the sim published them: the same payloads (images byte-exact from
their RawImage channels, every other array typed by the key's declared schema), in the
recorded order, spaced by recorded sim time divided by ``rate``. So perception, the handle
detector or a user's own service can be run again offline on what the robot saw.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from services.common.errors import BadRequest
from services.contracts.keys import all_keys
from services.recorder.bridge import IMAGE_TAG

SENSOR_KEYS = ("sim/camera/range", "sim/robot/state")
_NP = {"32FC1": np.float32, "16UC1": np.uint16}


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def raw_image(data: bytes) -> np.ndarray:
    """A foxglove.RawImage (protobuf) as an array: width 2 and height 3 (fixed32), encoding 4,
    data 6."""
    fields: dict[int, Any] = {}
    i = 0
    while i < len(data):
        tag, i = _varint(data, i)
        num, wire = tag >> 3, tag & 7
        if wire == 0:
            fields[num], i = _varint(data, i)
        elif wire == 2:
            n, i = _varint(data, i)
            fields[num] = data[i:i + n]
            i += n
        elif wire == 5:  # fixed32: width, height, step
            fields[num] = int.from_bytes(data[i:i + 4], "little")
            i += 4
        elif wire == 1:
            i += 8
        else:
            raise BadRequest(f"RawImage: unsupported protobuf wire type {wire}", "recording")
    enc = bytes(fields.get(4, b"")).decode()
    if enc not in _NP:
        raise BadRequest(f"RawImage encoding {enc!r} is not 32FC1 or 16UC1", "recording")
    h, w = int(fields.get(3, 0)), int(fields.get(2, 0))
    return np.frombuffer(bytes(fields.get(6, b"")), dtype=np.dtype(_NP[enc]).newbyteorder("<")
                         ).reshape(h, w).astype(_NP[enc])


def iter_messages(path: str | Path, status: dict | None = None) -> Iterator[tuple[Any, Any]]:
    """(channel, message) in file order. A recording whose recorder was killed has no
    footer: it is read up to its last whole chunk, and ``status["truncated"]`` says so."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.reader import NonSeekingReader

    if status is not None:
        status["truncated"] = False
    with open(path, "rb") as f:
        try:
            for _schema, channel, message in NonSeekingReader(f).iter_messages(
                    log_time_order=False):
                yield channel, message
        except (EndOfFile, McapError):
            if status is not None:
                status["truncated"] = True


def read_streams(path: str | Path, keys: Iterable[str] = SENSOR_KEYS,
                 status: dict | None = None) -> Iterator[tuple[int, str, dict]]:
    """(log time ns, key, payload) of the recorded ``keys``, in recorded order."""
    from services.recorder.records import from_record

    want = {f"/bus/{k}": k for k in keys}
    schemas = {f"{d.service}/{d.path}": (d.schema_out or d.schema_in)
               for d in all_keys() if d.kind == "pub"}
    images: dict[str, np.ndarray] = {}
    image_topics = {"/camera/range", "/camera/amplitude"}
    for channel, message in iter_messages(path, status):
        topic = channel.topic
        if topic in image_topics:
            images[topic] = raw_image(message.data)
            continue
        key = want.get(topic)
        if key is None:
            continue
        rec = json.loads(message.data)
        for field, ref in list(rec.items()):
            if isinstance(ref, dict) and IMAGE_TAG in ref:
                img = images.get(ref[IMAGE_TAG])
                if img is None:
                    raise BadRequest(f"{topic}: {field} refers to {ref[IMAGE_TAG]}, which "
                                     "holds no image before it", "recording")
                rec[field] = img
        yield message.log_time, key, from_record(rec, schemas.get(key))


def replay(bus: Any, path: str | Path, *, rate: float = 1.0,
           keys: Iterable[str] = SENSOR_KEYS, stop: threading.Event | None = None,
           status: dict | None = None) -> dict:
    """Publish the streams; ``rate`` 2 plays twice as fast, 0 as fast as the bus takes."""
    pubs: dict[str, Any] = {}
    counts: dict[str, int] = {}
    t_wall0 = time.monotonic()
    t_log0: int | None = None
    log_time = 0
    for log_time, key, payload in read_streams(path, keys, status):
        if stop is not None and stop.is_set():
            break
        if t_log0 is None:
            t_log0 = log_time
        if rate > 0:
            due = t_wall0 + (log_time - t_log0) / 1e9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        pub = pubs.get(key)
        if pub is None:
            service, _, sub = key.partition("/")
            pub = pubs[key] = bus.publisher(service, sub, express=False, block=True)
        pub.put(payload)
        counts[key] = counts.get(key, 0) + 1
    return {"published": counts, "wall_s": time.monotonic() - t_wall0,
            "sim_s": 0.0 if t_log0 is None else (log_time - t_log0) / 1e9}


def _episodes(frames: list[dict]) -> list[tuple[int, int, float]]:
    """(episode, tick, t) per message: the sim's clock restarts with each scene reset, so a
    drop of ``t`` starts the next episode."""
    out, ep, last = [], 0, -1.0
    for f in frames:
        t = float(f["t"])
        if t < last:
            ep += 1
        last = t
        out.append((ep, int(f["tick"]), t))
    return out


def match_frames(live: list[dict], again: list[dict]) -> list[tuple[dict, dict]]:
    """Pairs of perception/objects messages of the same frame, matched by (episode, tick,
    t), a frame published twice pairing in order. A live frame with no replayed twin (a
    thinned recording) is passed over."""
    where: dict[tuple[int, int, float], list[int]] = {}
    for i, k in enumerate(_episodes(again)):
        where.setdefault(k, []).append(i)
    used: dict[tuple[int, int, float], int] = {}
    pairs = []
    for a, k in zip(live, _episodes(live), strict=True):
        n = used.get(k, 0)
        if n < len(where.get(k, ())):
            pairs.append((a, again[where[k][n]]))
            used[k] = n + 1
    return pairs


def centre_differences(pairs: list[tuple[dict, dict]]) -> tuple[float, int]:
    """The largest difference (m, any axis) between matched objects' centres, and how many
    pairs saw another number of objects."""
    worst, mismatched = 0.0, 0
    for a, b in pairs:
        ca = sorted(tuple(np.asarray(o["center"]).tolist()) for o in a["objects"])
        cb = sorted(tuple(np.asarray(o["center"]).tolist()) for o in b["objects"])
        if len(ca) != len(cb):
            mismatched += 1
            continue
        for x, y in zip(ca, cb, strict=True):
            worst = max(worst, float(np.max(np.abs(np.subtract(x, y)))))
    return worst, mismatched
