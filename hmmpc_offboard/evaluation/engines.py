"""Where runs execute: in this process, in a local process pool, or on a Ray cluster.

Owns the `Engine` interface (``engine.run(tasks, on_done)``: every task is run once and
``on_done(task, outcome)`` is called in this process as each finishes, in completion order),
the three engines and `RunFailure` (what a run that produced no output reports). One engine
is the embedded default (`LocalEngine`: ``workers = 1`` runs in this process, more in a
``ProcessPoolExecutor``); `RayEngine` submits the same function to Ray (the optional
``ray`` extra), on a local instance or an existing cluster (``address``).

Isolation: a Python exception in a run is caught in the worker and reported as
``RunFailure("error", ...)``; it never stops the other runs. A worker *process* that dies
(segfault, OOM killer) breaks a ``ProcessPoolExecutor`` and every run in flight with it, so
the local engine re-runs each of those alone in a fresh one-worker pool: the run that
crashes again is reported ``RunFailure("crashed", ...)``, the others finish normally. Ray
isolates tasks itself (``max_retries = 0``: a crashed task is reported, not retried).

At most ``2 x workers`` runs are in flight, so a killed campaign loses only those (the
caller journals every finished run, see `hmmpc_offboard.evaluation.campaign`).

Every worker process warms up (numba cache load, first solver calls) once per controller
before its first run of it, outside the runs' timed loops.
"""

from __future__ import annotations

import dataclasses
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Protocol

from hmmpc_offboard.control.factory import ControllerSpec
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.montecarlo import RunOutput, RunTask, run_task, warm_up

__all__ = ["ENGINES", "Engine", "LocalEngine", "RayEngine", "RunFailure", "make_engine"]

ENGINES = ("local", "ray")


@dataclasses.dataclass(frozen=True)
class RunFailure:
    """A run without output: ``kind`` is "error" (an exception in the run) or "crashed"
    (its worker process died)."""

    kind: str
    message: str


OnDone = Callable[[RunTask, "RunOutput | RunFailure"], None]
RunFn = Callable[[RunTask], "RunOutput | RunFailure"]


class Engine(Protocol):
    workers: int
    name: str

    def run(self, tasks: Sequence[RunTask], on_done: OnDone) -> None: ...


_WARM: set[tuple[ControllerSpec, str]] = set()


def guarded_run(task: RunTask) -> RunOutput | RunFailure:
    """`run_task` in a worker: warmed up first, exceptions turned into `RunFailure`."""
    try:
        key = (task.spec, task.cfg.name)
        if key not in _WARM:
            warm_up(task.cfg, task.nominal, [task.controller])
            _WARM.add(key)
        return run_task(task)
    except Exception as exc:  # a run's bug must not stop the campaign: report it
        return _failure(exc)


def _single_threaded_blas() -> None:
    """A pool worker's BLAS on one thread: ``workers`` processes each running OpenBLAS's
    default pool oversubscribe the cores (measured: 1.9 vs 2.55 runs/s with 2 workers on 2
    cores). Ray does the same for its workers (OMP_NUM_THREADS = 1)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def _failure(exc: BaseException) -> RunFailure:
    return RunFailure("error", traceback.format_exception_only(exc)[-1].strip())


def _call(fn: RunFn, task: RunTask) -> RunOutput | RunFailure:
    try:
        return fn(task)
    except Exception as exc:  # the same isolation for a run function that is not guarded
        return _failure(exc)


class LocalEngine:
    """This process (``workers == 1``) or a local process pool."""

    name = "local"

    def __init__(self, workers: int = 1, run: RunFn | None = None) -> None:
        if not (isinstance(workers, int) and 1 <= workers <= 256):
            raise ConfigError(f"workers = {workers!r}: allowed integers in [1, 256]")
        self.workers = workers
        # What a worker calls per task: `guarded_run`, or a wrapper of it (tests inject
        # faults this way).
        self._fn = run or guarded_run

    def run(self, tasks: Sequence[RunTask], on_done: OnDone) -> None:
        if self.workers == 1 or len(tasks) == 1:
            for task in tasks:
                on_done(task, _call(self._fn, task))
            return
        pending = list(reversed(tasks))  # pop() from the end keeps submission order
        while pending:
            suspects = self._pool_pass(pending, on_done, self.workers)
            # The pool broke: run each run that was in flight alone, to find the culprit.
            for task in suspects:
                if self._pool_pass([task], on_done, 1):
                    on_done(task, RunFailure("crashed", "worker process died during the run"))

    def _pool_pass(self, pending: list[RunTask], on_done: OnDone, workers: int) -> list[RunTask]:
        """Run from ``pending`` (consumed) until it is empty or the pool breaks; returns the
        runs that were in flight when it broke (empty if it did not)."""
        window = 2 * workers
        with ProcessPoolExecutor(
            max_workers=min(workers, len(pending)), initializer=_single_threaded_blas
        ) as pool:
            flying: dict[Future, RunTask] = {}
            while pending or flying:
                while pending and len(flying) < window:
                    try:
                        fut = pool.submit(self._fn, task := pending.pop())
                    except BrokenProcessPool:
                        # The pool broke after the last wait (a worker died since): this
                        # run never started, so it goes back to the queue, not to suspects.
                        pending.append(task)
                        return self._abandon(flying)
                    flying[fut] = task
                done, _ = wait(flying, return_when=FIRST_COMPLETED)
                broken = []
                for fut in done:
                    task = flying.pop(fut)
                    try:
                        out = fut.result()
                    except BrokenProcessPool:
                        broken.append(task)
                        continue
                    except Exception as exc:  # raised in the worker, outside a guard
                        out = _failure(exc)
                    on_done(task, out)
                if broken:
                    return broken + self._abandon(flying)
        return []

    @staticmethod
    def _abandon(flying: dict[Future, RunTask]) -> list[RunTask]:
        for fut in flying:
            fut.cancel()
        return list(flying.values())


class RayEngine:
    """Ray tasks: a local instance with ``workers`` CPUs, or the cluster at ``address``
    (``ray start --head`` on one machine; every node needs this package installed)."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError(
                "engine 'ray': ray is not installed (pip install -e \".[ray]\")"
            ) from None
        if workers is not None and not (isinstance(workers, int) and 1 <= workers <= 100_000):
            raise ConfigError(f"workers = {workers!r}: allowed integers in [1, 100000]")
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kw = {"include_dashboard": False, "log_to_driver": False}
            if address is None:
                ray.init(num_cpus=workers, **kw)
            else:
                ray.init(address=address, **kw)
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(guarded_run)

    def run(self, tasks: Sequence[RunTask], on_done: OnDone) -> None:
        ray = self._ray
        pending = list(reversed(tasks))
        window = 2 * self.workers
        flying: dict[object, RunTask] = {}
        while pending or flying:
            while pending and len(flying) < window:
                task = pending.pop()
                flying[self._remote.remote(task)] = task
            done, _ = ray.wait(list(flying), num_returns=1)
            for ref in done:
                task = flying.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    out = RunFailure("error", str(exc).strip().splitlines()[-1])
                except ray.exceptions.RayError as exc:  # worker died, node lost, ...
                    out = RunFailure("crashed", type(exc).__name__)
                on_done(task, out)

    def shutdown(self) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def make_engine(name: str, workers: int | None, address: str | None = None) -> Engine:
    """An engine by name; ``workers`` None means every CPU the engine sees."""
    if name == "local":
        import os

        if address is not None:
            raise ConfigError("--address is for engine 'ray' only")
        return LocalEngine(workers or os.cpu_count() or 1)
    if name == "ray":
        return RayEngine(workers, address)
    raise ConfigError(f"engine = {name!r}: allowed {', '.join(ENGINES)}")
