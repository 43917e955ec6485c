"""Pick and build an executor by name (python-can style): ``make_executor(jobs=, ray=)``."""

from __future__ import annotations

from kestrel.cli import InputError
from kestrel.executor.base import Executor
from kestrel.executor.local import LocalExecutor
from kestrel.executor.ray_backend import FLEET_HINT, RayExecutor

#: backend name → class; the Ray module is imported only when a RayExecutor is made
BACKENDS: dict[str, type[Executor]] = {"local": LocalExecutor, "ray": RayExecutor}

__all__ = ["BACKENDS", "FLEET_HINT", "make_executor"]


def make_executor(jobs: int | None = None, ray: str | None = None, *,
                  allow_non_loopback: bool = False) -> Executor:
    """The executor a sweep runs on.

    ``ray`` None: the local backend, ``jobs`` processes (default 1: in this process).
    ``ray`` ``"auto"``, ``"local"`` or a cluster address: the Ray backend
    (:class:`~kestrel.executor.ray_backend.RayExecutor`; ``jobs`` as there). Bad values and a
    missing Ray are :class:`~kestrel.cli.InputError` (one line; the latter names the
    ``fleet`` extra)."""
    if jobs is not None and int(jobs) < 1:
        raise InputError(f"--jobs must be >= 1, got {jobs}")
    if ray is None:
        return BACKENDS["local"](1 if jobs is None else int(jobs))
    address = str(ray).strip()
    if not address:
        raise InputError("--ray needs auto, local or a cluster address (HOST:PORT)")
    return BACKENDS["ray"](address, jobs, allow_non_loopback=allow_non_loopback)
