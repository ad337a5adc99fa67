"""Dask runs the trials: one trial is minutes of CPU over six processes, so the same sweep
runs on this machine's LocalCluster or on a scheduler with more workers, and
``as_completed`` reports progress and failures as they happen.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import sys
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, TextIO

from orchestrator.sweep.spec import TrialSpec
from orchestrator.sweep.trial import failed_result, listening_sockets, run_trial


def local_cluster(workers: int, dashboard: bool = False) -> Any:
    """A LocalCluster whose every socket is on 127.0.0.1 (scheduler, nannies, workers, HTTP).

    Without --dashboard the scheduler's HTTP endpoint (health, metrics) still listens, so it
    gets a random loopback port rather than 8787, which a second sweep would find taken.
    """
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        scheduler_port=0, dashboard_address="127.0.0.1:0" if dashboard else None,
        worker_dashboard_address=None,
        scheduler_kwargs=None if dashboard else {"dashboard": False,
                                                 "dashboard_address": "127.0.0.1:0"})



def cluster_info(client: Any, cluster: Any | None, dashboard: bool = False) -> dict[str, Any]:
    nthreads = dict(client.nthreads())
    info: dict[str, Any] = {
        "kind": "local" if cluster is not None else "scheduler",
        "scheduler": client.scheduler.address, "workers": sorted(nthreads),
        "nthreads": int(sum(nthreads.values())), "dashboard": None, "listening": None}
    if dashboard:
        with contextlib.suppress(Exception):
            info["dashboard"] = client.dashboard_link
    if cluster is not None:
        pids = [os.getpid(), *client.run(os.getpid).values()]
        listening = listening_sockets(pids)
        info["listening"] = listening
        info["loopback_only"] = all(s["ip"] == "127.0.0.1" for s in listening)
    return info


class DaskRunner:
    """Runs trials as Dask tasks; yields (trial, result) as they complete."""

    def __init__(self, workers: int = 1, scheduler: str | None = None, dashboard: bool = False,
                 err: TextIO | None = None) -> None:
        self.workers, self.scheduler, self.dashboard = workers, scheduler, dashboard
        self.err = err or sys.stderr
        self.info: dict[str, Any] = {}
        self.nthreads = workers
        self.on_ready: Callable[[int], Any] | None = None

    def __call__(self, trials: Sequence[TrialSpec]) -> Iterator[tuple[TrialSpec, dict]]:
        from distributed import Client, as_completed

        cluster = None
        if self.scheduler:
            client = Client(self.scheduler, timeout="20s")
        else:
            cluster = local_cluster(self.workers, self.dashboard)
            client = Client(cluster)
        futures: dict[Any, TrialSpec] = {}
        try:
            self.info = cluster_info(client, cluster, self.dashboard and cluster is not None)
            self.nthreads = max(1, self.info["nthreads"])
            if self.on_ready is not None:
                self.on_ready(self.nthreads)
            self.err.write(f"sweep: dask {self.info['kind']} cluster at "
                           f"{self.info['scheduler']}, {self.nthreads} worker thread(s)\n")
            if self.dashboard:
                if importlib.util.find_spec("bokeh") is None:
                    self.err.write("sweep: --dashboard needs bokeh (pip install bokeh)\n")
                self.err.write(f"sweep: dashboard {self.info.get('dashboard')}\n")
            for t in trials:
                key = f"sweep-{t.sweep_id}-{t.trial_id}-{uuid.uuid4().hex[:8]}"
                futures[client.submit(run_trial, t, key=key, pure=False)] = t
            for fut in as_completed(list(futures)):
                t = futures.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker, an unpicklable...
                    res = failed_result(t, f"the Dask task failed: {type(exc).__name__}: "
                                           f"{exc}")
                yield t, res
        finally:
            if futures:
                with contextlib.suppress(Exception):
                    client.cancel(list(futures))
            with contextlib.suppress(Exception):
                client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()


Runner = Callable[[Sequence[TrialSpec]], Iterable[tuple[TrialSpec, dict]]]
