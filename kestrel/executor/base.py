"""The executor interface: keyed tasks in, results in key order out, failures kept per key.

A backend implements :meth:`Executor._run` (yield each task's outcome as it finishes); the
interface does the rest the same way for every backend: results in the order of the keys,
the progress bar fed with the keys of finished tasks, a failed task recorded with its key
while the others run on.
"""

from __future__ import annotations

import logging
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from threadpoolctl import threadpool_limits

from kestrel.cli import EXPECTED_ERRORS, InputError

log = logging.getLogger(__name__)

R = TypeVar("R")

Progress = Callable[..., Iterable[str]]
"""``progress(keys, total=n)`` wraps the keys of the finished tasks (in the order they finish),
e.g. ``lambda it, total: kestrel.progress.progress(it, total=total, desc="folds")``; the
executor drains what it returns."""

Outcome = tuple[bool, Any]
"""``(True, value)`` or ``(False, TaskFailure)``: what one task gave back."""


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised: its key, the error's class and message, the traceback text, and
    whether it was bad input (an error :func:`kestrel.cli.run_main` reports as one line)."""

    key: str
    error: str
    message: str
    traceback: str = ""
    expected: bool = False

    def line(self) -> str:
        """One line naming the task and what went wrong."""
        what = self.message if self.expected else f"{self.error}: {self.message}"
        return f"task {self.key!r} failed: {what}"


def run_task(fn: Callable[[Any], Any], key: str, item: Any) -> Outcome:
    """Run one task where it landed (this process, a pool worker, a Ray worker) with one
    BLAS thread (the same arithmetic on every backend); an exception becomes a
    :class:`TaskFailure` carrying ``key``."""
    try:
        with threadpool_limits(1):
            return True, fn(item)
    except Exception as exc:
        return False, TaskFailure(key, type(exc).__name__, str(exc), traceback.format_exc(),
                                  isinstance(exc, EXPECTED_ERRORS))


class SweepError(RuntimeError):
    """Some tasks of a sweep failed; ``result`` holds the others' results."""

    def __init__(self, result: SweepResult) -> None:
        self.result = result
        fails = [result.failures[k] for k in result.keys if k in result.failures]
        n_done, n = len(result.done), len(result.keys)
        head = fails[0].line() if len(fails) == 1 else (
            f"{len(fails)} tasks failed ({', '.join(repr(f.key) for f in fails[:3])}"
            f"{', …' if len(fails) > 3 else ''}); first: {fails[0].line()}")
        super().__init__(f"{head} ({n_done} of {n} tasks done, their results kept)")


class SweepInputError(SweepError, InputError):
    """A :class:`SweepError` whose every failure was bad input (reported as one line)."""


@dataclass
class SweepResult(Generic[R]):
    """What a sweep gave: ``keys`` in task order, ``done`` (key → result) and ``failures``
    (key → :class:`TaskFailure`)."""

    keys: tuple[str, ...]
    done: dict[str, R] = field(default_factory=dict)
    failures: dict[str, TaskFailure] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failures

    def completed(self) -> list[tuple[str, R]]:
        """(key, result) of the tasks that finished, in task order."""
        return [(k, self.done[k]) for k in self.keys if k in self.done]

    def values(self) -> list[R]:
        """Every result in task order; :class:`SweepError` (:class:`SweepInputError` when all
        failures were bad input) if any task failed."""
        if self.failures:
            for f in self.failures.values():
                log.debug("task %r failed:\n%s", f.key, f.traceback)
            cls = (SweepInputError if all(f.expected for f in self.failures.values())
                   else SweepError)
            raise cls(self)
        return [self.done[k] for k in self.keys]


class Executor(ABC):
    """Runs ``fn`` on every task of a sweep; see :meth:`map`."""

    name = "executor"

    def map(self, fn: Callable[[Any], R], tasks: Mapping[str, Any], *,
            progress: Progress | None = None,
            on_result: Callable[[str, R], None] | None = None) -> SweepResult[R]:
        """``fn(item)`` for every ``key → item`` of ``tasks``.

        ``fn`` (with whatever it closes over, e.g. a :func:`functools.partial` holding the
        data every task reads) is shipped once per worker, the items one per task.
        ``progress`` wraps the keys of finished tasks (a progress bar); ``on_result(key,
        value)`` is called here, in the calling process, as each task finishes (e.g. to
        save partial results). Every task runs even when some fail."""
        keys = tuple(tasks)
        if not all(isinstance(k, str) for k in keys):
            raise TypeError("task keys must be strings")
        result: SweepResult[R] = SweepResult(keys)

        def finished() -> Iterator[str]:
            for key, (ok, value) in self._run(fn, [(k, tasks[k]) for k in keys]):
                if ok:
                    result.done[key] = value
                    if on_result is not None:
                        on_result(key, value)
                else:
                    result.failures[key] = value
                yield key

        stream = finished()
        for _ in progress(stream, total=len(keys)) if progress is not None else stream:
            pass
        return result

    @abstractmethod
    def _run(self, fn: Callable[[Any], Any], tasks: list[tuple[str, Any]]
             ) -> Iterator[tuple[str, Outcome]]:
        """Yield ``(key, outcome)`` of every task, in the order they finish."""

    def close(self) -> None:
        """Release the backend's resources (nothing for the local pool)."""
        return None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
