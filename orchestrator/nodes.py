"""Thin py_trees nodes over the bus: send in initialise(), poll in update().

A tick never blocks on the bus. ``initialise()`` starts the request on a worker thread and the
reply lands in a slot (a Future); ``update()`` only looks at the slot: RUNNING until it is
filled, then SUCCESS (the reply goes on the blackboard) or FAILURE (the error becomes the
feedback message). ``terminate()`` of an interrupted motion sends the service's cancel
request (force_control/cancel) so the arm stops when a Timeout decorator fires or a parent
gives up. Timeouts and retries are py_trees decorators (see :func:`request`); besides, a
read-only request whose service went away or timed out is sent once more after the service
is back (:func:`request_retrying`), and any other request fails saying it was not retried.

The Bus arrives in ``setup(bus=...)`` (or a constructor argument); ``setup`` also checks that
the service holds its liveliness token. Everything a behaviour reads or writes is a key of one
blackboard namespace, registered in ``__init__`` so the blackboard's access checks apply.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future
from typing import Any, Protocol

import py_trees
from py_trees.common import Access, Status

from services.common.errors import BusTimeout, RemoteError, ScaffoldError, ServiceGone
from services.contracts.access import effect


class BusLike(Protocol):
    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any: ...

    def alive(self, timeout: float = 1.0) -> set[str]: ...


RETRIED = (ServiceGone, BusTimeout)  # the service left mid-request, or did not answer
BACK_WITHIN_S = 30.0  # how long a read waits for its service to be alive again


def is_read_only(service: str, path: str) -> bool:
    """Whether ``service/path`` only reads (services.contracts.access): sending it twice
    cannot do anything twice, so only such a request is retried."""
    return effect(service, path) == "read"


class NotRetried(ScaffoldError):
    """A request that changes state failed the way a read would be retried (its service
    went away, or no reply came): it may have taken effect, so it is not sent again."""

    def __init__(self, service: str, path: str, cause: BaseException) -> None:
        super().__init__(f"{service}/{path} failed ({describe(cause)}); not retried: it "
                         "changes state and may have taken effect (see scaffold status)")
        self.cause = cause


def request_retrying(
    bus: BusLike,
    service: str,
    path: str,
    payload: Any = None,
    *,
    timeout: float = 5.0,
    read_only: Callable[[str, str], bool] = is_read_only,
    attempts: int = 2,
    back_within_s: float = BACK_WITHIN_S,
) -> Any:
    """``bus.request``, surviving a service restart for reads: on ServiceGone or BusTimeout
    a request ``read_only(service, path)`` accepts waits for the service to be alive again
    (``bus.wait_for``, when the bus has it) and is sent again, ``attempts`` times in all;
    any other request fails at once with :class:`NotRetried`."""
    for attempt in range(1, attempts + 1):
        try:
            return bus.request(service, path, payload, timeout=timeout)
        except RETRIED as exc:
            if not read_only(service, path):
                raise NotRetried(service, path, exc) from exc
            if attempt >= attempts:
                raise
            wait_for = getattr(bus, "wait_for", None)
            if wait_for is not None:
                wait_for([service], timeout=back_within_s)
    raise AssertionError("unreachable")


#: set when a worker's request ends: the tree ticks again at once instead of at its next
#: period (each step of a stage waited ~10 ms on average for the timer, with the sim held)
WAKE = threading.Event()


class SetupError(ScaffoldError):
    """A behaviour cannot run: no bus, or its service is not up."""


Payload = Mapping[str, Any] | Callable[["View"], Mapping[str, Any]]


class View:
    """Item access to the blackboard keys a behaviour registered (``view["snapshot"]``)."""

    def __init__(self, client: py_trees.blackboard.Client) -> None:
        self._client = client

    def __getitem__(self, key: str) -> Any:
        return self._client.get(key)

    def __setitem__(self, key: str, value: Any) -> None:
        self._client.set(key, value, overwrite=True)

    def get(self, key: str, default: Any = None) -> Any:
        return self._client.get(key) if self._client.exists(key) else default

    def __contains__(self, key: str) -> bool:
        return self._client.exists(key)


class StepFailed(ScaffoldError):
    """Raised by a Compute function: the step fails with this message as feedback."""


# what a payload or a judgement raises on a reply it cannot use: the step fails, named
DATA_ERRORS = (StepFailed, KeyError, IndexError, TypeError, ValueError)


def _client(owner: py_trees.behaviour.Behaviour, namespace: str, reads: Iterable[str],
            writes: Iterable[str]) -> py_trees.blackboard.Client:
    bb = owner.attach_blackboard_client(name=owner.name, namespace=namespace)
    writes = list(writes)
    for key in writes:
        bb.register_key(key=key, access=Access.WRITE)
    for key in reads:
        if key not in writes:
            bb.register_key(key=key, access=Access.READ)
    return bb


class AsyncBehaviour(py_trees.behaviour.Behaviour):
    """Runs ``work()`` on a worker thread per activation; update() only polls its Future."""

    def __init__(self, name: str, namespace: str, *, reads: Sequence[str] = (),
                 writes: Sequence[str] = ()) -> None:
        super().__init__(name)
        self.namespace = namespace
        self.bb = _client(self, namespace, reads, writes)
        self.view = View(self.bb)
        self.bus: BusLike | None = None
        self._future: Future | None = None
        self._gen = 0

    # subclasses ------------------------------------------------------------------------------
    def prepare(self) -> Callable[[], Any]:
        """Build the blocking call from the blackboard (on the tick thread); raise StepFailed."""
        raise NotImplementedError

    def finish(self, result: Any) -> Status:
        """Store the result; return SUCCESS or FAILURE (feedback_message says why)."""
        return Status.SUCCESS

    def cancel(self) -> None:
        """Stop the remote activity of an interrupted request (default: nothing to stop)."""

    # lifecycle -------------------------------------------------------------------------------
    def setup(self, **kwargs: Any) -> None:
        bus = kwargs.get("bus", self.bus)
        if bus is None:
            raise SetupError(f"{self.name}: no bus given to setup()")
        self.bus = bus

    def initialise(self) -> None:
        self._gen += 1
        self.feedback_message = ""
        future: Future = Future()
        self._future = future
        try:
            call = self.prepare()
        except DATA_ERRORS as exc:
            future.set_exception(StepFailed(f"cannot build the request: {describe(exc)}"))
            return

        def run() -> None:
            try:
                future.set_result(call())
            except BaseException as exc:  # noqa: BLE001 - handed to update() as the failure
                future.set_exception(exc)
            finally:
                WAKE.set()

        threading.Thread(target=run, name=f"bt-{self.name}", daemon=True).start()

    def update(self) -> Status:
        future = self._future
        if future is None or not future.done():
            return Status.RUNNING
        exc = future.exception()
        if exc is not None:
            self.feedback_message = describe(exc)
            return Status.FAILURE
        try:
            return self.finish(future.result())
        except DATA_ERRORS as err:
            self.feedback_message = describe(err)
            return Status.FAILURE

    def terminate(self, new_status: Status) -> None:
        future = self._future
        if new_status == Status.INVALID and future is not None and not future.done():
            self.feedback_message = "interrupted"
            self.cancel()
        self._future = None


def describe(exc: BaseException) -> str:
    if isinstance(exc, KeyError):
        return f"missing {exc}"
    if isinstance(exc, RemoteError):
        field = f" (field {exc.field})" if exc.field else ""
        return f"{exc.code}: {exc.message}{field}"
    return str(exc) or type(exc).__name__


class BusRequest(AsyncBehaviour):
    """One query: payload (a dict or a function of the blackboard) -> reply on ``result_key``.

    ``check(view, reply)`` may raise StepFailed to turn an answered request into a failure
    (e.g. a reply saying nothing was found). ``cancel`` names the (service, path) that stops
    the activity, queried when the behaviour is interrupted while the reply is outstanding.
    """

    def __init__(
        self,
        name: str,
        service: str,
        path: str,
        payload: Payload | None = None,
        *,
        namespace: str,
        result_key: str | None = None,
        reads: Sequence[str] = (),
        writes: Sequence[str] = (),
        bus_timeout_s: float = 30.0,
        cancel: tuple[str, str] | None = None,
        check: Callable[[View, Any], None] | None = None,
        bus: BusLike | None = None,
    ) -> None:
        super().__init__(name, namespace, reads=reads,
                         writes=[*writes, *([result_key] if result_key else [])])
        self.service = service
        self.path = path
        self.payload = payload if payload is not None else {}
        self.result_key = result_key
        self.bus_timeout_s = bus_timeout_s
        self.cancel_key = cancel
        self.check = check
        self.bus = bus
        self.cancels = 0

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        alive = kwargs.get("alive")
        if alive is None:
            assert self.bus is not None
            alive = self.bus.alive()
        if self.service not in alive:
            raise SetupError(f"{self.name}: service {self.service!r} is not up "
                             f"(alive: {sorted(alive)})")

    def prepare(self) -> Callable[[], Any]:
        body = self.payload(self.view) if callable(self.payload) else self.payload
        bus, service, path, timeout = self.bus, self.service, self.path, self.bus_timeout_s
        assert bus is not None
        self.feedback_message = f"{service}/{path} ..."
        return lambda: request_retrying(bus, service, path, dict(body), timeout=timeout)

    def finish(self, result: Any) -> Status:
        if self.check is not None:
            self.check(self.view, result)
        if self.result_key:
            self.view[self.result_key] = result
        self.feedback_message = f"{self.service}/{self.path} answered"
        return Status.SUCCESS

    def cancel(self) -> None:
        if self.cancel_key is None or self.bus is None:
            return
        self.cancels += 1
        service, path = self.cancel_key
        try:  # a short, non-deferred query: stop the arm before the tree moves on
            self.bus.request(service, path, {}, timeout=2.0)
        except ScaffoldError as exc:
            self.feedback_message = f"cancel failed: {describe(exc)}"


class Procedure(AsyncBehaviour):
    """A multi-request procedure (e.g. the camera calibration) run off the tick thread.

    ``fn(bus, view)`` returns the value stored on ``result_key``; it may publish progress
    through ``self.feedback_message`` via the ``say`` it is given.
    """

    def __init__(self, name: str, fn: Callable[[BusLike, View, Callable[[str], None]], Any], *,
                 namespace: str, result_key: str | None = None, reads: Sequence[str] = (),
                 cancel: tuple[str, str] | None = None, bus: BusLike | None = None) -> None:
        super().__init__(name, namespace, reads=reads,
                         writes=[result_key] if result_key else [])
        self.fn = fn
        self.result_key = result_key
        self.cancel_key = cancel
        self.bus = bus
        self._said = ""

    def prepare(self) -> Callable[[], Any]:
        bus, view = self.bus, self.view
        assert bus is not None

        def say(msg: str) -> None:
            self._said = msg

        return lambda: self.fn(bus, view, say)

    def update(self) -> Status:
        status = super().update()
        if status == Status.RUNNING and self._said:
            self.feedback_message = self._said
        return status

    def finish(self, result: Any) -> Status:
        if self.result_key:
            self.view[self.result_key] = result
        return Status.SUCCESS

    def cancel(self) -> None:
        if self.cancel_key is not None and self.bus is not None:
            try:
                self.bus.request(*self.cancel_key, {}, timeout=2.0)
            except ScaffoldError:
                pass


class Compute(py_trees.behaviour.Behaviour):
    """A pure step on the blackboard (judge, choose, record): instant, no bus.

    ``fn(view)`` returns None (SUCCESS) or a str (SUCCESS with that feedback); raising
    StepFailed fails the step with its message.
    """

    def __init__(self, name: str, fn: Callable[[View], str | None], *, namespace: str,
                 reads: Sequence[str] = (), writes: Sequence[str] = ()) -> None:
        super().__init__(name)
        self.fn = fn
        self.view = View(_client(self, namespace, reads, writes))

    def update(self) -> Status:
        try:
            msg = self.fn(self.view)
        except DATA_ERRORS as exc:
            self.feedback_message = describe(exc)
            return Status.FAILURE
        self.feedback_message = msg or ""
        return Status.SUCCESS


class Condition(Compute):
    """A Compute used as a test (a Selector's "already so?"): its FAILURE is an answer, not
    an error, so the live display does not print it and it is never a tree's reason."""

    quiet_failure = True


def request(name: str, service: str, path: str, payload: Payload | None = None, *,
            namespace: str, timeout_s: float = 30.0, retries: int = 0,
            **kwargs: Any) -> py_trees.behaviour.Behaviour:
    """A BusRequest under a Timeout decorator (and a Retry when ``retries`` > 0).

    The bus's own timeout is a little longer than the decorator's, so the tree's Timeout
    (which cancels the motion) is what fires first.
    """
    node: py_trees.behaviour.Behaviour = BusRequest(
        name, service, path, payload, namespace=namespace, bus_timeout_s=timeout_s + 5.0,
        **kwargs)
    node = py_trees.decorators.Timeout(f"{name} (<= {timeout_s:g} s)", node, duration=timeout_s)
    if retries > 0:
        node = py_trees.decorators.Retry(f"{name} (x{retries + 1})", node, retries + 1)
    return node
