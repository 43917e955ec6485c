"""The default executor: this process (``jobs=1``) or a local process pool of ``jobs`` workers.

The pool is :class:`concurrent.futures.ProcessPoolExecutor` with the platform's default
start method (fork on Linux), so the task function and the data it closes over reach each
worker once, when the worker starts (pool initializer), not once per task. A worker that dies
(killed, out of memory) breaks the pool and takes down every task not finished by then: each
of those is run again alone in a fresh one-worker pool (so a task that kills its worker takes
no other with it), ``retries`` times at most, and then recorded as failed; finished results
are kept.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from kestrel.executor.base import Executor, Outcome, TaskFailure, run_task

_WORKER_FN: list[Callable[[Any], Any]] = []


def _init_worker(fn: Callable[[Any], Any]) -> None:
    _WORKER_FN[:] = [fn]


def _pool_task(key: str, item: Any) -> Outcome:
    return run_task(_WORKER_FN[0], key, item)


class LocalExecutor(Executor):
    """Tasks in this process (``jobs=1``, or a single task) or in a pool of ``jobs``
    processes on this machine; ``retries``: how often tasks lost with a dead worker are
    run again."""

    name = "local"

    def __init__(self, jobs: int = 1, retries: int = 1) -> None:
        if int(jobs) < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        if int(retries) < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.jobs = int(jobs)
        self.retries = int(retries)

    def __repr__(self) -> str:
        return f"LocalExecutor(jobs={self.jobs})"

    def _run(self, fn: Callable[[Any], Any], tasks: list[tuple[str, Any]]
             ) -> Iterator[tuple[str, Outcome]]:
        if self.jobs == 1 or len(tasks) <= 1:
            for key, item in tasks:
                yield key, run_task(fn, key, item)
            return
        lost = yield from self._pool_round(fn, tasks, self.jobs)
        for task in lost:   # each alone, so one task that kills its worker takes no other
            yield from self._isolated(fn, task)

    def _isolated(self, fn: Callable[[Any], Any], task: tuple[str, Any]
                  ) -> Iterator[tuple[str, Outcome]]:
        """Run one task lost with a dead worker again in a pool of its own, ``retries``
        times at most."""
        for _ in range(self.retries):
            if not (yield from self._pool_round(fn, [task], 1)):
                return
        key = task[0]
        yield key, (False, TaskFailure(
            key, "WorkerDied", f"its worker process died ({self.retries + 1} attempts)"))

    @staticmethod
    def _pool_round(fn: Callable[[Any], Any], tasks: list[tuple[str, Any]], jobs: int
                    ) -> Generator[tuple[str, Outcome], None, list[tuple[str, Any]]]:
        """Run ``tasks`` in one pool of ``jobs`` workers; return those lost with a broken
        pool (a worker died: every task not finished by then), in task order."""
        order = {key: i for i, (key, _) in enumerate(tasks)}
        lost: list[tuple[str, Any]] = []
        with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)),
                                 initializer=_init_worker, initargs=(fn,)) as pool:
            futures = {pool.submit(_pool_task, key, item): (key, item) for key, item in tasks}
            for fut in as_completed(futures):
                key, item = futures[fut]
                try:
                    outcome = fut.result()
                except BrokenProcessPool:
                    lost.append((key, item))
                    continue
                except Exception as exc:  # the result or the arguments did not pickle
                    outcome = (False, TaskFailure(key, type(exc).__name__, str(exc)))
                yield key, outcome
        return sorted(lost, key=lambda t: order[t[0]])
