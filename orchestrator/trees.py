"""Running a stage tree: setup against the bus, tick until done, draw it live.

The tree is drawn with py_trees.display.unicode_tree and its statuses, redrawn as it ticks
when the output is a terminal; anything else (a pipe, a log, CI) gets one line per status
change, so a log reads as a history. Loops show "episode k of N" in their feedback.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TextIO

import py_trees
from py_trees.common import Access, Status

from orchestrator.nodes import WAKE, BusLike, Compute, StepFailed, View, request
from services.common.errors import ConfigError, ScaffoldError


class TreeFailed(ScaffoldError):
    """A tree ended in FAILURE; the message is the failing step's own explanation."""


def new_namespace(tree: str) -> str:
    """A blackboard namespace of its own for every tree run (the blackboard is global)."""
    return f"/{tree.replace('-', '_')}_{uuid.uuid4().hex[:8]}"


def board(namespace: str, initial: Mapping[str, Any]) -> View:
    """Write the tree's inputs on its blackboard; returns a view that can read every key."""
    client = py_trees.blackboard.Client(name="runner", namespace=namespace)
    for key, value in initial.items():
        client.register_key(key=key, access=Access.WRITE)
        client.set(key, value, overwrite=True)
    return View(client)


def read_board(namespace: str, keys: list[str]) -> dict[str, Any]:
    client = py_trees.blackboard.Client(name="reader", namespace=namespace)
    out = {}
    for key in keys:
        client.register_key(key=key, access=Access.READ)
        if client.exists(key):
            out[key] = client.get(key)
    return out


# --- display ----------------------------------------------------------------------------------


class LiveDisplay:
    """Post-tick handler: redraw the tree on a TTY, else print status changes as lines."""

    def __init__(self, out: TextIO, *, tty: bool | None = None, min_redraw_s: float = 0.2,
                 snapshot: py_trees.visitors.SnapshotVisitor | None = None) -> None:
        self.out = out
        self.snapshot = snapshot  # with one, a TTY shows only the path ticked this time
        self.tty = out.isatty() if tty is None else tty
        self.min_redraw_s = min_redraw_s
        self.t0 = time.monotonic()
        self._last: dict[uuid.UUID, tuple[Status, str]] = {}
        self._drawn = 0.0
        self._changed = False

    def __call__(self, tree: py_trees.trees.BehaviourTree) -> None:
        changes = []
        for node in tree.root.iterate():
            now = (node.status, node.feedback_message)
            if self._last.get(node.id) != now:
                changes.append(node)
                self._last[node.id] = now
                self._changed = True
        if self.tty:
            t = time.monotonic()
            done = tree.root.status in (Status.SUCCESS, Status.FAILURE)
            if self._changed and (t - self._drawn >= self.min_redraw_s or done):
                self.out.write("\x1b[H\x1b[2J" + self.render(tree.root, t - self.t0))
                self.out.flush()
                self._drawn, self._changed = t, False
            return
        for node in changes:
            if not self._worth_a_line(node, tree.root):
                continue
            msg = f" -- {node.feedback_message}" if node.feedback_message else ""
            self.out.write(f"[{time.monotonic() - self.t0:7.1f} s] {node.name}: "
                           f"{node.status.value}{msg}\n")
        if changes:
            self.out.flush()


    def render(self, root: py_trees.behaviour.Behaviour, elapsed_s: float) -> str:
        """Loop progress on top, then the tree (the ticked path, if a snapshot is kept)."""
        progress = [n.feedback_message for n in root.iterate()
                    if isinstance(n, Compute) and n.name.startswith("next ")
                    and n.feedback_message and n.status != Status.INVALID]
        head = f"[{elapsed_s:7.1f} s] {root.name}: {root.status.value}"
        if progress:
            head += "  |  " + "  |  ".join(progress)
        if self.snapshot is not None and root.status == Status.RUNNING:
            body = py_trees.display.unicode_tree(
                root, show_only_visited=True, show_status=False,
                visited=self.snapshot.visited,
                previously_visited=self.snapshot.previously_visited)
        else:
            body = py_trees.display.unicode_tree(root, show_status=True)
        return f"{head}\n{body}\n"

    @staticmethod
    def _worth_a_line(node: py_trees.behaviour.Behaviour,
                      root: py_trees.behaviour.Behaviour) -> bool:
        """Leaves when they finish, anything that fails, the root at the end."""
        if node.status == Status.INVALID:
            return False
        if node is root:
            return node.status != Status.RUNNING
        if node.status == Status.FAILURE:
            return not (isinstance(node, py_trees.decorators.Decorator)
                        or getattr(node, "quiet_failure", False))
        return not node.children and node.status == Status.SUCCESS


class StatusPublisher:
    """Post-tick handler: each status change of a leaf (and of the root) as a sample on
    ``orchestrator/status``, so a recording or a live view shows what the tree did when."""

    def __init__(self, bus: BusLike) -> None:
        self.put = getattr(bus, "put", None)  # test buses without publications: a no-op
        self.t0 = time.monotonic()
        self._last: dict[uuid.UUID, tuple[Status, str]] = {}

    def __call__(self, tree: py_trees.trees.BehaviourTree) -> None:
        if self.put is None:
            return
        root = tree.root
        for node in root.iterate():
            now = (node.status, node.feedback_message)
            if self._last.get(node.id) == now:
                continue
            self._last[node.id] = now
            if node.status == Status.INVALID or (node.children and node is not root
                                                 and node.status != Status.FAILURE):
                continue
            try:
                self.put("orchestrator", "status", {
                    "tree": root.name, "node": node.name, "status": node.status.value,
                    "message": node.feedback_message or "",
                    "wall_s": round(time.monotonic() - self.t0, 3)})
            except Exception:  # noqa: BLE001 - showing the tree must never stop it
                self.put = None


def failure_reason(root: py_trees.behaviour.Behaviour) -> str:
    """The deepest failed node's feedback: what went wrong, in its own words."""
    reason = ""
    for node in root.iterate():
        if getattr(node, "quiet_failure", False):
            continue
        if node.status == Status.FAILURE and node.feedback_message and not node.children:
            reason = f"{node.name}: {node.feedback_message}"
    if not reason:
        for node in root.iterate():
            if node.status == Status.FAILURE and node.feedback_message:
                reason = f"{node.name}: {node.feedback_message}"
    return reason or f"{root.name} failed"


@dataclass
class RunResult:
    status: Status
    ticks: int
    wall_s: float
    reason: str = ""
    blackboard: dict[str, Any] = field(default_factory=dict)


def run_tree(root: py_trees.behaviour.Behaviour, bus: BusLike, *, out: TextIO | None = None,
             period_s: float = 0.02, timeout_s: float | None = None,
             alive: set[str] | None = None, tty: bool | None = None) -> RunResult:
    """Setup every behaviour with the bus, tick until SUCCESS/FAILURE (or ``timeout_s``):
    again as soon as a request ends (nodes.WAKE), else every ``period_s`` (for timeouts)."""
    tree = py_trees.trees.BehaviourTree(root)
    if alive is None:
        alive = bus.alive()
    tree.setup(bus=bus, alive=alive)
    tree.add_post_tick_handler(StatusPublisher(bus))
    if out is not None:
        snapshot = py_trees.visitors.SnapshotVisitor()
        tree.add_visitor(snapshot)
        tree.add_post_tick_handler(LiveDisplay(out, tty=tty, snapshot=snapshot))
    t0 = time.monotonic()
    try:
        while True:
            WAKE.clear()  # before the tick: a request ending during it wakes the next one
            tree.tick()
            if root.status in (Status.SUCCESS, Status.FAILURE):
                break
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                root.stop(Status.INVALID)  # interrupts: running motions get cancelled
                return RunResult(Status.FAILURE, tree.count, time.monotonic() - t0,
                                 f"{root.name}: no result within {timeout_s:g} s")
            WAKE.wait(period_s)
    except BaseException:
        root.stop(Status.INVALID)
        raise
    finally:
        tree.shutdown()
    reason = failure_reason(root) if root.status == Status.FAILURE else ""
    return RunResult(root.status, tree.count, time.monotonic() - t0, reason)


# --- fragments shared by the stage trees ------------------------------------------------------


@dataclass(frozen=True)
class Timeouts:
    """Seconds per kind of step (wall time; the sim runs faster than real time)."""

    query_s: float = 20.0
    motion_s: float = 180.0
    calibrate_s: float = 900.0
    train_s: float = 300.0
    settle_s: float = 0.5  # sim s after a spawn, before perceiving: the object comes to rest

    def __post_init__(self) -> None:
        if self.settle_s < 0:
            raise ConfigError("settle_s", "must be >= 0")
        for name in ("query_s", "motion_s", "calibrate_s", "train_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, "must be > 0")


def next_item(ns: str, *, counter: str, items: str, item: str,
              label: str = "episode") -> Compute:
    """Advance a loop counter and take its item (an orientation); feedback: k of N."""

    def step(v: View) -> str:
        k = int(v[counter]) + 1
        todo = list(v[items])
        if k >= len(todo):
            raise StepFailed(f"no {label} {k + 1}: only {len(todo)} planned")
        v[counter] = k
        v[item] = todo[k]
        what = f"{todo[k]:g}" if isinstance(todo[k], (int, float)) else str(todo[k])
        return f"{label} {k + 1} of {len(todo)} ({item} {what})"

    return Compute(f"next {label}", step, namespace=ns, reads=[items],
                   writes=[counter, item])


def loop(name: str, ns: str, n: int, body: list[py_trees.behaviour.Behaviour], *,
         counter: str = "episode", items: str = "yaws", item: str = "yaw",
         label: str = "episode", retries: int = 1) -> py_trees.behaviour.Behaviour:
    """Reset the counter, then Repeat [next item, Retry(body)] n times.

    A failed episode (a bus error, nothing perceived) is retried once and then fails the
    loop; a grasp that does not hold is not a failure here, it is a recorded outcome.
    """
    seq = py_trees.composites.Sequence(f"{label} steps", memory=True, children=body)
    guarded: py_trees.behaviour.Behaviour = seq
    if retries > 0:
        guarded = py_trees.decorators.Retry(f"{label} (x{retries + 1})", seq, retries + 1)
    one = py_trees.composites.Sequence(f"one {label}", memory=True, children=[
        next_item(ns, counter=counter, items=items, item=item, label=label), guarded])

    def start(v: View) -> str:
        v[counter] = -1
        return f"{n} {label}s"

    return py_trees.composites.Sequence(name, memory=True, children=[
        Compute(f"start {label}s", start, namespace=ns, writes=[counter]),
        py_trees.decorators.Repeat(f"{label} loop", one, n)])


def settle_time(t: Timeouts, seconds: float) -> float:
    """Wall seconds allowed for ``seconds`` of sim time (a loaded machine runs it slower)."""
    return t.query_s + 20.0 * seconds


def settle(ns: str, t: Timeouts, seconds: float, name: str = "settle"
           ) -> py_trees.behaviour.Behaviour:
    """Let ``seconds`` of sim time pass (sim/clock step_s): an idle sim holds still, so a
    spawned object comes to rest only while time is let pass, and on the same tick each run."""
    return request(f"{name} ({seconds:g} s sim time)", "sim", "clock",
                   {"step_s": float(seconds)}, namespace=ns, timeout_s=settle_time(t, seconds))


def spawn_scene(ns: str, t: Timeouts, *, caregiver: bool, seed: int,
                caregiver_cfg: Mapping[str, Any] | None = None, counter: str = "episode",
                ) -> list[py_trees.behaviour.Behaviour]:
    """Reset, spawn the episode's object at its yaw, caregiver on/off, let it settle."""

    def spawn(v: View) -> dict:
        return {"object": v["object"], "xy": v["xy"], "yaw_deg": float(v["yaw"])}

    def care(v: View) -> dict:
        body = {"enabled": caregiver, "seed": seed + int(v[counter])}
        body.update(caregiver_cfg or {})
        return body

    return [
        request("reset", "sim", "scene/reset", lambda v: {"seed": seed + int(v[counter])},
                namespace=ns, reads=[counter], timeout_s=t.query_s),
        request("spawn", "sim", "scene/spawn", spawn, namespace=ns,
                reads=["object", "xy", "yaw"], result_key="spawned", timeout_s=t.query_s),
        request("caregiver " + ("on" if caregiver else "off"), "sim", "caregiver/config", care,
                namespace=ns, reads=[counter], timeout_s=t.query_s),
        settle(ns, t, t.settle_s),
    ]


def perceive(ns: str, t: Timeouts, key: str,
             name: str = "perceive") -> py_trees.behaviour.Behaviour:
    return request(name, "perception", "snapshot", {"fresh": True}, namespace=ns,
                   result_key=key, timeout_s=t.query_s, retries=1)


Builder = Callable[..., py_trees.behaviour.Behaviour]
