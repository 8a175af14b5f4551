"""The planner's trajectory documents: the ``trajectory`` message of every accepted plan
(docs/WIRE.md), built in worker processes at the lowest CPU priority.

A document costs O(plan duration) (samples at DOC_RATE, eq. 25 metrics at DOC_METRICS_RATE):
tens to hundreds of ms of a core for a plan of tens of seconds, which in the planner's own
process would stall the planning and the streaming of every robot.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import multiprocessing
import os
import signal
import threading
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

from twr.services.wire import MSGPACK, encode

DOC_RATE = 100.0  # [Hz] samples of the trajectory document
# [Hz] grid of the document's eq. 25 metrics: within 2e-4 of the 2 kHz values on random
# plans of both modes, at a quarter of the cost (at 2 kHz the metrics were 90 % of a
# document: 30 ms of a core for a 17 s plan, 13 plans/s in the 20-robot fleet).
DOC_METRICS_RATE = 500.0
DOC_TIMEOUT = 60.0  # [s] a document the worker has not built by then is built here


@dataclass
class DocResult:
    """A trajectory document built for one plan: its metrics and its encoded bytes; both
    None when the plan was replaced before its turn came (nothing is published then)."""

    metrics: dict[str, Any] | None
    payload: bytes | None


def build_document(traj: Any, plan_id: str, t0: float, timing: dict[str, float | None],
                   fmt: str = MSGPACK) -> DocResult:
    """The ``trajectory`` message of a plan (in the document worker, or in-process).

    ``fmt`` MSGPACK (the default): msgpack whose ``samples`` arrays are packed float64
    (docs/WIRE.md), built and decoded at the cost of a copy; JSON: the same document with
    lists, several times dearer for both ends (float formatting and parsing dominate)."""
    doc = traj.to_dict(sample_rate=DOC_RATE, metrics_rate=DOC_METRICS_RATE,
                       packed=fmt == MSGPACK)
    doc.update({"plan_id": plan_id, "t0": t0, "timing": timing})
    return DocResult(doc.get("metrics"), encode(doc, fmt))


def _doc_worker_init() -> None:
    # Documents are best effort: the simulators, the planner's streaming and the planning
    # itself come first on the CPU.  SCHED_IDLE (Linux) runs the worker only on a core that
    # nothing else wants, and any other thread that wakes up preempts it at once; at nice 10
    # it still took time slices from the simulator and the Zenoh threads, which delayed
    # references by tens of ms under load.  The planner stops its workers itself.
    with contextlib.suppress(OSError):
        os.nice(10)
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_IDLE"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the forked planner's handler
    parent = os.getppid()

    def orphaned() -> None:  # a planner killed with SIGKILL leaves no worker behind
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=orphaned, name="twr-docs-parent", daemon=True).start()


class DocumentQueue:
    """Builds trajectory documents (and the metrics of plan summaries) in worker processes.

    A document costs O(plan duration), holding the GIL for most of it (module docstring);
    here it runs in ``workers`` processes at a lower priority.  One job per robot is built
    at a time; a plan replaced by a newer one before its turn gets no document
    (``DocResult(None, None)``): under load the newest plan of every robot wins.
    Each job's ``then(result)`` runs in the service's follow-up thread via ``later``.
    """

    def __init__(self, workers: int, later: Any, superseded: Any,
                 log: logging.Logger, pool: ProcessPoolExecutor | None = None,
                 fmt: str = MSGPACK) -> None:
        self._fmt = fmt
        self._later = later
        self._superseded = superseded
        self.log = log
        self._cond = threading.Condition()
        self._pending: dict[str, list[tuple[Any, ...]]] = {}
        self._order: collections.deque[str] = collections.deque()
        self._busy: set[str] = set()
        self._closed = False
        self._pool: ProcessPoolExecutor | None = pool or make_doc_pool(workers, "spawn")
        # Until a worker answers (a spawned one imports numpy and the planner first: seconds
        # on a busy machine), documents are built in this process.
        self._ready = self._pool.submit(int)
        self._threads = [threading.Thread(target=self._loop, name=f"twr-docs-{i}", daemon=True)
                         for i in range(workers)]
        for t in self._threads:
            t.start()

    def add(self, robot: str, plan_id: str, traj: Any, t0: float,
            timing: dict[str, float | None], args_of: Any, then: Any) -> bool:
        """Queue a document; ``then(*args_of(result))`` follows.  False when closed."""
        with self._cond:
            if self._closed or self._pool is None:
                return False
            if robot not in self._pending:
                self._pending[robot] = []
                self._order.append(robot)
            self._pending[robot].append((plan_id, traj, t0, dict(timing), args_of, then))
            self._cond.notify()
        return True

    def _next(self) -> tuple[str, list[tuple[Any, ...]]] | None:
        """The jobs of the first robot in line whose jobs nobody builds (under _cond)."""
        for robot in self._order:
            if robot not in self._busy:
                self._order.remove(robot)
                self._busy.add(robot)
                return robot, self._pending.pop(robot)
        return None

    def _loop(self) -> None:
        while True:
            with self._cond:
                picked = None
                while not self._closed and (picked := self._next()) is None:
                    self._cond.wait()
                if picked is None:
                    return
            robot, jobs = picked
            try:
                for plan_id, traj, t0, timing, args_of, then in jobs:
                    self._later(then, *args_of(self._build(robot, plan_id, traj, t0, timing)))
            finally:
                with self._cond:
                    self._busy.discard(robot)
                    self._cond.notify_all()

    def _build(self, robot: str, plan_id: str, traj: Any, t0: float,
               timing: dict[str, float | None]) -> DocResult:
        if self._superseded(robot, plan_id):
            return DocResult(None, None)
        try:
            pool = self._pool
            if pool is None:
                raise RuntimeError("document workers closed")
            if self._ready.done():
                return pool.submit(build_document, traj, plan_id, t0, timing,
                                   self._fmt).result(
                    DOC_TIMEOUT)
        except Exception:
            self.log.warning("document worker failed for %s; building it here:\n%s",
                             plan_id, traceback.format_exc())
        try:
            return build_document(traj, plan_id, t0, timing, self._fmt)
        except Exception:
            self.log.error("cannot build the document of %s:\n%s", plan_id,
                           traceback.format_exc())
            return DocResult(None, None)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        for t in self._threads:
            t.join(timeout=2.0)
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


def make_doc_pool(workers: int, method: str = "fork") -> ProcessPoolExecutor:
    """The document workers.  ``main`` forks them before it opens the Zenoh session (no
    threads to copy yet; the children start at once with the planner already imported)."""
    pool = ProcessPoolExecutor(max_workers=max(1, workers),
                               mp_context=multiprocessing.get_context(method),
                               initializer=_doc_worker_init)
    if method == "fork":
        # Fork every worker now, before any thread exists (ProcessPoolExecutor starts them
        # on demand otherwise).
        for fut in [pool.submit(time.sleep, 0.05) for _ in range(max(1, workers))]:
            fut.result()
    return pool

