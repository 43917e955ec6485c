"""One executor for every sweep: a local process pool by default, a Ray cluster when asked.

A sweep is a mapping of stable task keys (``"pack P03"``, ``"N=200 trial=4"``) to task
arguments and one function; :meth:`Executor.map` runs the function on every argument and
returns the results in the order of the keys, whatever order they finished in. A task that
fails is recorded with its key and the others' results are kept (:class:`SweepResult`);
:meth:`SweepResult.values` then raises one :class:`SweepError` naming the failed keys.

- :mod:`kestrel.executor.base` — the :class:`Executor` interface and the sweep results.
- :mod:`kestrel.executor.local` — the default: in this process (``jobs=1``) or a process
  pool of ``jobs`` workers; no dependency beyond the standard library.
- :mod:`kestrel.executor.ray_backend` — Ray (the optional ``fleet`` extra), imported only
  when asked for.
- :mod:`kestrel.executor.registry` — :func:`make_executor` picks and builds a backend.
- :mod:`kestrel.executor.options` — the ``--jobs`` / ``--ray`` options every sweep command
  shares, and the executor they ask for.

Results do not depend on the backend: a task's seed comes from its key (the caller derives
it from the fold, seed or size the key names), never from the worker that ran it or the order
tasks finished in, and every task runs with one BLAS thread on every backend.
"""

from kestrel.executor.base import Executor, SweepError, SweepResult, TaskFailure
from kestrel.executor.options import add_executor_options, executor_from_args
from kestrel.executor.registry import FLEET_HINT, make_executor

__all__ = [
    "FLEET_HINT", "Executor", "SweepError", "SweepResult", "TaskFailure",
    "add_executor_options", "executor_from_args", "make_executor",
]
