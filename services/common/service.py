"""The service base: one shape for every process on the bus.

A service declares its queryables and subscriptions in ``setup()``; requests and samples
are queued to the service's main thread, so domain logic (physics, IK, SQLite) is
single-threaded and never runs on zenoh's callback threads. A malformed payload is
answered with an error reply naming the field straight from the callback, so garbage
never reaches the domain code and never stops the service.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import dataclasses
import logging
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import zenoh

from services.common.bus import MAX_PAYLOAD_BYTES, Bus, Pub, alive_key
from services.common.codec import decode, encode
from services.common.config import (
    BusConfig,
    add_common_args,
    bus_config_from_args,
    data_dir_from_args,
    load_config,
)
from services.common.errors import (
    BadRequest,
    CodecError,
    ConfigError,
    Internal,
    RequestError,
    ScaffoldError,
)
from services.common.stackdump import dump_stacks_on_signal
from services.contracts.keys import KeyDoc, Schema

log = logging.getLogger("scaffold.service")

Handler = Callable[["Request"], "dict | None"]


VALIDATE_ENV = "SCAFFOLD_VALIDATE_REPLIES"
#: after a request this large, hand freed heap back to the OS once the service is idle again
TRIM_AFTER_BYTES = 1024 * 1024
TRIM_DELAY_S = 0.2  # after the last large request (its buffers freed by zenoh's thread too)


def _libc_trim() -> Callable[[], object] | None:
    """glibc's malloc_trim(0), or None elsewhere: glibc keeps freed arena memory mapped, so
    one large request would otherwise leave the process that much bigger for good."""
    name = ctypes.util.find_library("c")
    try:
        fn = ctypes.CDLL(name or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: fn(0)


_TRIM = _libc_trim()


def malloc_trim() -> bool:
    """Hand the heap's free pages back to the OS (glibc); False where there is no glibc."""
    if _TRIM is None:
        return False
    _TRIM()
    return True


LOG_RATE = 50.0  # log records per second a service publishes at most (a burst: one second's)
# The watchdog's limits (health says ok: false past them, and compose restarts the service
# after a few such answers). The main loop turns at least every step() timeout (0.1 s) and
# after every event it runs; one request handler may run longer (a training, a scene reset)
# and has its own, wider limit. Overridable per process by these environment variables.
LOOP_STALL_ENV = "SCAFFOLD_LOOP_STALL_S"
HANDLER_STALL_ENV = "SCAFFOLD_HANDLER_STALL_S"
LOOP_STALL_S = 2.0
HANDLER_STALL_S = 30.0


class BusLogHandler(logging.Handler):
    """A service's log records on ``<service>/log`` too, for the recorder and ``scaffold
    echo``: level, logger, message, wall time. Rate-limited (a token bucket of ``LOG_RATE``
    per second) so a looping warning cannot flood the bus; what is held back is counted."""

    def __init__(self, pub: Pub, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.pub = pub
        self.tokens = LOG_RATE
        self.stamp = time.monotonic()
        self.suppressed = 0

    def emit(self, record: logging.LogRecord) -> None:
        now = time.monotonic()
        self.tokens = min(LOG_RATE, self.tokens + (now - self.stamp) * LOG_RATE)
        self.stamp = now
        if self.tokens < 1.0:
            self.suppressed += 1
            return
        self.tokens -= 1.0
        try:
            self.pub.put({"level": record.levelname, "logger": record.name,
                          "message": record.getMessage(), "wall_t": record.created})
        except Exception:  # noqa: BLE001 - logging must never raise into the service
            self.suppressed += 1


def validate_replies() -> bool:
    """Check every reply against its key's declared output schema (the test suite sets
    SCAFFOLD_VALIDATE_REPLIES=1; off in production, where it would cost a re-decode)."""
    return os.environ.get(VALIDATE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def _env_seconds(name: str, default: float) -> float:
    try:
        value = float(os.environ.get(name, ""))
    except ValueError:
        return default
    return value if value > 0 else default


def declaration(service: str, path: str, kind: str = "query") -> KeyDoc:
    """The declared key (services/contracts/keys/<service>.py) a handler is registered
    against: its input and output schemas come from there and nowhere else."""
    from services.contracts.keys import all_keys

    for k in all_keys():
        if k.service == service and k.path == path and k.kind == kind:
            return k
    raise ConfigError(f"{service}/{path}", f"no {kind} key {service}/{path} is declared: "
                      f"register a KeyDoc for it (services/contracts/keys/{service}.py)")


class Request:
    """A received query; answer it once with reply() or fail(), now or later (deferred)."""

    __slots__ = ("_query", "payload", "key", "params", "done", "_service", "received",
                 "schema_out")

    def __init__(self, query: zenoh.Query, payload: dict, service: Service,
                 schema_out: Schema | None = None) -> None:
        self._query = query
        self.schema_out = schema_out
        self.payload = payload
        self.key = str(query.key_expr)
        self.params = {k: v for k, v in query.parameters}
        self.done = False
        self._service = service
        self.received = time.monotonic()

    def reply(self, obj: Any) -> None:
        if self.done:
            return
        try:
            data = encode(obj)  # once: validated (when asked) and sent
        except CodecError as exc:
            self.done = True
            log.error("could not reply on %s: %s", self.key, exc)
            self._service.counters["errors"] += 1
            self._query.drop()
            return
        if self.schema_out is not None:
            try:  # what the client will decode, against the key's declared reply
                self.schema_out.validate(decode(data))
            except (RequestError, CodecError) as exc:
                field = getattr(exc, "field", "payload")
                log.error("reply on %s does not match %s: %s", self.key, self.schema_out.name,
                          exc)
                self.fail(Internal(f"the reply does not match its declared schema "
                                   f"{self.schema_out.name}: {field}: {exc}"))
                return
        self.done = True
        try:
            self._query.reply(self._query.key_expr, data)
        except zenoh.ZError as exc:
            log.error("could not reply on %s: %s", self.key, exc)
            self._service.counters["errors"] += 1
        finally:
            self._query.drop()

    def fail(self, exc: RequestError) -> None:
        if self.done:
            return
        self.done = True
        self._service.counters["errors"] += 1
        try:
            self._query.reply_err(encode(exc.to_reply()))
        except zenoh.ZError as err:
            log.error("could not send error reply on %s: %s", self.key, err)
        finally:
            self._query.drop()


class Service:
    """Base class: subclass, set ``name``, declare keys in ``setup()``, fill ``state()``."""

    name: ClassVar[str] = "service"

    def __init__(self, bus_cfg: BusConfig, data_dir: Path, config: Any = None) -> None:
        self.bus_cfg = bus_cfg
        self.data_dir = Path(data_dir)
        self.config = config
        self.stopping = False
        self.bus: Bus = None  # type: ignore[assignment]  # set in run()
        self.counters: Counter[str] = Counter()
        self.log = logging.getLogger(f"scaffold.{self.name}")
        self._events: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._declared: list[Any] = []
        self.query_paths: list[str] = []
        self.subscribed: list[str] = []
        self._latest: dict[str, Any] = {}
        self._latest_lock = threading.Lock()
        # held while the main thread runs an event, and by a hot subscription's handler
        # running on zenoh's thread: domain state is still touched by one thread at a time
        self._main_lock = threading.Lock()
        self._hot_queued = 0  # hot samples queued (main busy): later ones queue behind them
        self.overwritten: Counter[str] = Counter()  # latest-only samples replaced unprocessed
        self._token: Any = None
        self._started = time.monotonic()
        self._trim_due = 0.0  # monotonic time to trim the heap at (0 = nothing to do)
        self.trims = 0
        self._loop_seen: float | None = None  # set by step(): the main loop's last turn
        self._handling: tuple[str, float] | None = None  # the request handler running now
        self.loop_stall_s = _env_seconds(LOOP_STALL_ENV, LOOP_STALL_S)
        self.handler_stall_s = _env_seconds(HANDLER_STALL_ENV, HANDLER_STALL_S)
        self._stall_logged = False

    # ---- declarations -------------------------------------------------------------------
    def add_query(self, path: str, handler: Handler, *, inline: bool = False) -> None:
        """Serve the declared key ``<service>/<path>`` with ``handler`` (it returns a reply
        map, or None to defer). Its payload is validated against the declaration's input
        schema, and with SCAFFOLD_VALIDATE_REPLIES=1 each reply against its output schema."""
        doc = declaration(self.name, path)
        schema_in = doc.schema_in
        key = self.bus.key(self.name, path)
        schema_out = doc.schema_out if validate_replies() else None

        def on_query(query: zenoh.Query) -> None:
            self.counters["queries"] += 1
            size = len(query.payload) if query.payload is not None else 0
            if size > TRIM_AFTER_BYTES:
                self._trim_due = time.monotonic() + TRIM_DELAY_S
            try:
                if size > MAX_PAYLOAD_BYTES:
                    raise BadRequest(f"{size / 1e6:.1f} MB, more than the limit of "
                                     f"{MAX_PAYLOAD_BYTES / 1e6:.0f} MB", "payload")
                raw = query.payload.to_bytes() if size else b""
                payload = decode(raw) if raw else {}
                if schema_in is not None:
                    payload = schema_in.validate(payload)
                elif payload is not None and not isinstance(payload, dict):
                    raise BadRequest(f"expected a map, got {type(payload).__name__}", "payload")
            except CodecError as exc:
                Request(query, {}, self).fail(BadRequest(exc.message, exc.field))
                return
            except RequestError as exc:
                Request(query, {}, self).fail(exc)
                return
            req = Request(query, payload, self, schema_out)
            if inline:
                self._dispatch(handler, req, watched=False)
            else:
                self._events.put(lambda: self._dispatch(handler, req))

        self._declared.append(self.bus.session.declare_queryable(key, on_query))
        self.query_paths.append(path)

    def _dispatch(self, handler: Handler, req: Request, watched: bool = True) -> None:
        if watched:  # the watchdog measures a running handler against its own limit
            self._handling = (getattr(req, "key", "?"), time.monotonic())
        try:
            result = handler(req)
        except RequestError as exc:
            req.fail(exc)
            return
        except Exception as exc:  # a bug in a handler must not kill the service
            self.log.error("handler for %s failed:\n%s", req.key, traceback.format_exc())
            req.fail(Internal(f"{type(exc).__name__}: {exc}"))
            return
        finally:
            if watched:
                self._handling = None
                self._loop_seen = time.monotonic()
        if result is not None:
            req.reply(result)

    def add_subscription(
        self,
        service: str,
        path: str,
        handler: Callable[[dict], None],
        schema: Schema | None = None,
        *,
        latest: bool = False,
        hot: bool = False,
    ) -> None:
        """Samples run ``handler`` on the main thread; ``latest`` keeps only the newest one.

        ``hot``: the handler runs at once on zenoh's thread when the main thread is free
        (no handoff between threads: the lockstep loop's latency), else it is queued as any
        sample, and the samples after it queue behind it, so their order is kept."""
        if hot:
            lock, count = self._main_lock, self._latest_lock

            def run_queued(msg: Any) -> None:
                with count:
                    self._hot_queued -= 1
                handler(msg)

            def on_msg(msg: Any, _key: str) -> None:
                with count:
                    now = self._hot_queued == 0 and lock.acquire(blocking=False)
                    if not now:
                        self._hot_queued += 1
                if not now:
                    self._events.put(lambda: run_queued(msg))
                    return
                try:
                    handler(msg)
                finally:
                    lock.release()
        elif latest:
            slot = f"{service}/{path}"

            def take() -> None:
                with self._latest_lock:
                    msg = self._latest.pop(slot)
                handler(msg)

            def on_msg(msg: Any, _key: str) -> None:
                with self._latest_lock:
                    first = slot not in self._latest
                    if not first:
                        self.overwritten[slot] += 1
                    self._latest[slot] = msg
                if first:
                    self._events.put(take)
        else:

            def on_msg(msg: Any, _key: str) -> None:
                self._events.put(lambda: handler(msg))

        self._declared.append(self.bus.subscribe(service, path, on_msg, schema=schema))
        self.subscribed.append(f"{service}/{path}")

    def publisher(self, path: str, *, express: bool = True, block: bool = False,
                  service: str | None = None) -> Pub:
        """A publisher on ``<service>/<path>``: this service's own key unless ``service``
        names another (force_control publishes the sim's command key)."""
        pub = self.bus.publisher(service or self.name, path, express=express, block=block)
        self._declared.append(pub)
        return pub

    def declare(self, entity: Any, subscribed: str | None = None) -> Any:
        """Keep a zenoh entity declared by hand (a FIFO subscriber, a liveliness
        subscriber) so it is undeclared on stop; ``subscribed`` lists its key."""
        self._declared.append(entity)
        if subscribed is not None:
            self.subscribed.append(subscribed)
        return entity

    def post(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the main thread (from any thread)."""
        self._events.put(fn)

    # ---- to override --------------------------------------------------------------------
    def setup(self) -> None:
        """Declare keys and load persisted state."""

    def state(self) -> dict:
        return {}

    def teardown(self) -> None:
        """Release resources (simulator, database)."""

    def loop(self) -> None:
        while not self.stopping:
            self.step(0.1)

    # ---- machinery ----------------------------------------------------------------------
    def watchdog_reason(self, now: float | None = None) -> str | None:
        """Why the main thread is hung (None if it is not): a request handler running past
        ``handler_stall_s``, or the loop not turning for ``loop_stall_s`` outside a handler.
        Answered from zenoh's thread, so it reads the two stamps the main thread leaves."""
        now = time.monotonic() if now is None else now
        handling, seen = self._handling, self._loop_seen
        if handling is not None:
            key, since = handling
            if now - since > self.handler_stall_s:
                return (f"handler for {key} running {now - since:.1f} s "
                        f"(limit {self.handler_stall_s:g} s)")
            return None
        if seen is not None and now - seen > self.loop_stall_s:
            return f"main loop stalled {now - seen:.1f} s (limit {self.loop_stall_s:g} s)"
        return None

    def health(self) -> dict:
        """Liveness for compose's watchdog: ``ok`` is false while stopping or while the main
        thread is hung (see :meth:`watchdog_reason`); ``reason`` says which, where the
        declared reply schema has the field."""
        now = time.monotonic()
        seen = self._loop_seen
        handling = self._handling
        if handling is not None:  # a running handler is the loop's current turn
            seen = handling[1]
        reason = "stopping" if self.stopping else self.watchdog_reason(now)
        out = {
            "service": self.name,
            "ok": reason is None,
            "pid": os.getpid(),
            "ns": self.bus_cfg.ns,
            "uptime_s": now - self._started,
            "loop_age_s": 0.0 if seen is None else now - seen,  # 0 before the loop starts
        }
        if reason is not None:
            out["reason"] = reason
        if reason is not None and reason != "stopping" and not self._stall_logged:
            self.log.warning("health: %s", reason)  # once per stall, not per probe
        self._stall_logged = reason is not None
        return out

    def _state_reply(self, _req: Request) -> dict:
        out = dict(self.state())
        out["config"] = plain_config(self.config)  # provenance: the config as it runs
        out["bus"] = {
            "queries": self.counters["queries"],
            "errors": self.counters["errors"],
            "heap_trims": self.trims,
            "dropped": dict(self.bus.dropped),
            "overwritten": dict(self.overwritten),
            "queryables": list(self.query_paths),
            "subscriptions": list(self.subscribed),
        }
        return out

    def step(self, timeout: float) -> int:
        """Run queued events: wait up to ``timeout`` for the first, then drain the rest. Each
        turn and each event marks the loop's progress for the watchdog."""
        self._loop_seen = time.monotonic()
        try:
            fn = self._events.get(timeout=timeout) if timeout > 0 else self._events.get_nowait()
        except queue.Empty:
            self._loop_seen = time.monotonic()
            self._maybe_trim()
            return 0
        lock = self._main_lock
        with lock:
            fn()
        n = 1
        while n < 10_000:
            self._loop_seen = time.monotonic()
            try:
                fn = self._events.get_nowait()
            except queue.Empty:
                break
            with lock:
                fn()
            n += 1
        self._loop_seen = time.monotonic()
        del fn  # the last request and its payload, before a trim
        self._maybe_trim()
        return n

    def _maybe_trim(self) -> None:
        """Return the heap a large request grew to the OS, once it is over (not per frame)."""
        due = self._trim_due
        if due and time.monotonic() >= due:
            self._trim_due = 0.0
            if malloc_trim():
                self.trims += 1

    def stop(self) -> None:
        self.stopping = True
        self._events.put(lambda: None)

    def run(self) -> int:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.bus = Bus(self.bus_cfg)
        log_handler = BusLogHandler(self.bus.publisher(self.name, "log", express=False))
        self.log.addHandler(log_handler)
        try:
            self.setup()
            self.add_query("health", lambda _r: self.health(), inline=True)
            self.add_query("state", self._state_reply)
            self._token = self.bus.session.liveliness().declare_token(
                alive_key(self.bus_cfg.ns, self.name, str(self.bus.session.zid()))
            )
            self.log.info("%s ready on %s ns=%s", self.name, self.bus_cfg.endpoint, self.bus_cfg.ns)
            self.loop()
            return 0
        finally:
            self.stopping = True
            self.log.removeHandler(log_handler)
            if self._token is not None:
                self._token.undeclare()
            for d in self._declared:
                try:
                    d.undeclare()
                except zenoh.ZError:
                    pass
            try:
                self.teardown()
            finally:
                self.bus.close()
                self.log.info("%s stopped", self.name)


def plain_config(config: Any) -> Any:
    """A service config as plain JSON-able data (a report records it); None stays None."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        config = dataclasses.asdict(config)
    if isinstance(config, dict):
        return {str(k): plain_config(v) for k, v in config.items()}
    if isinstance(config, (list, tuple, set, frozenset)):
        items = sorted(config, key=repr) if isinstance(config, (set, frozenset)) else config
        return [plain_config(v) for v in items]
    if isinstance(config, Path):
        return str(config)
    if config is None or isinstance(config, (bool, int, float, str)):
        return config
    if hasattr(config, "tolist"):  # a numpy array or scalar
        return plain_config(config.tolist())
    return repr(config)


def configure_logging(level: str) -> None:
    logging.basicConfig(
        level=getattr(logging, str(level).upper(), logging.INFO),
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def main_for(
    service_cls: type[Service],
    config_cls: type | None = None,
    argv: list[str] | None = None,
    extra_args: Callable[[argparse.ArgumentParser], None] | None = None,
) -> int:
    """The entry point every ``python -m services.<name>`` shares."""
    parser = add_common_args(argparse.ArgumentParser(prog=f"services.{service_cls.name}"))
    if extra_args is not None:
        extra_args(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_level)
    dump_stacks_on_signal()
    try:
        bus_cfg = bus_config_from_args(args, role=service_cls.name)
        config = load_config(config_cls, args, service_cls.name) if config_cls else None
        if config is not None and extra_args is not None and hasattr(service_cls, "apply_args"):
            config = service_cls.apply_args(config, args)  # type: ignore[attr-defined]
    except ScaffoldError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    svc = service_cls(bus_cfg, data_dir_from_args(args), config)

    def on_signal(_signo: int, _frame: Any) -> None:
        svc.stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("main_for must run on the main thread")
    try:
        return svc.run()
    except ScaffoldError as exc:
        logging.getLogger("scaffold").error("%s failed: %s", service_cls.name, exc)
        return 1
