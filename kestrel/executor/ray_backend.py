"""Ray backend: the tasks of a sweep as Ray tasks on a cluster (the optional ``fleet`` extra).

Ray is imported when a :class:`RayExecutor` is made, never by importing this module, so the
default path needs no Ray. Where the tasks go (``address``):

- ``"local"`` — start a private one-node cluster on this machine, bound to 127.0.0.1:
  Ray's servers bind the node's IP address, which Ray takes from the network interface even
  when asked for 127.0.0.1, unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (no multi-node
  cluster) is set before Ray is imported; this module sets it (and
  ``RAY_USAGE_STATS_ENABLED=0``) for a local cluster, turns the dashboard off, and checks
  the node's address afterwards;
- ``"auto"`` — the cluster ``RAY_ADDRESS`` names or the one ``ray start`` last started on this
  machine, else a private local one as above;
- anything else — a cluster address as Ray takes it (``HOST:PORT`` of the head's GCS, or
  ``ray://HOST:10001`` for Ray Client).

A cluster whose nodes are off the loopback interface is refused (one line naming the
address) unless ``allow_non_loopback``. Each sweep puts the task function and the data it
closes over into the object store once (:func:`ray.put`); the tasks carry only their own
item. A task whose worker dies is retried by Ray (``max_retries``; a task that raised is not
retried: it failed on its input); after that it is recorded as failed, the others' results
kept.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
from collections.abc import Callable, Iterator
from typing import Any

from kestrel.cli import InputError
from kestrel.executor.base import Executor, Outcome, TaskFailure, run_task
from kestrel.loopback import check_host, is_loopback

log = logging.getLogger(__name__)

FLEET_HINT = "pip install 'kestrel[fleet]'"
"""How to install the optional Ray backend (named in the one-line error without it)."""

#: set before Ray is imported for a cluster on this machine only: Ray then takes 127.0.0.1 as
#: the node address (and binds its servers there) instead of the interface's address
LOCAL_ONLY_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


def import_ray() -> Any:
    """The ``ray`` module; :class:`InputError` naming the extra when it is not installed."""
    try:
        import ray
    except ImportError:
        raise InputError(f"--ray needs Ray, which is not installed: {FLEET_HINT}") from None
    return ray


def prefer_loopback() -> None:
    """Before a cluster is started on this machine: make Ray take 127.0.0.1 as the node
    address (:data:`LOCAL_ONLY_ENV`, read by Ray at import and by its child processes)."""
    os.environ.update(LOCAL_ONLY_ENV)
    constants = sys.modules.get("ray._private.ray_constants")
    if constants is not None:
        # Ray was imported before the variable was set: the flag it derived, as the variable
        # would have set it (the node address is checked after start-up either way)
        vars(constants).update(ENABLE_RAY_CLUSTER=False)


def _host_port(address: str) -> tuple[str, int | None]:
    """Host and port of ``HOST:PORT`` / ``ray://HOST:PORT`` (IPv6 in brackets)."""
    rest = address.split("://", 1)[-1].rstrip("/")
    if rest.startswith("["):
        host, _, tail = rest[1:].partition("]")
        port = tail.lstrip(":")
    else:
        host, _, port = rest.rpartition(":") if ":" in rest else (rest, "", "")
    return host, int(port) if port.isdigit() else None


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """One line, at once, when nothing listens at ``address`` (Ray itself retries for
    minutes before it gives up on a wrong address)."""
    host, port = _host_port(address)
    if port is None:
        raise InputError(f"--ray {address}: expected HOST:PORT (or ray://HOST:PORT)")
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise InputError(f"--ray {address}: no Ray cluster answers there "
                         f"({exc.strerror or exc})") from None


class RayExecutor(Executor):
    """Tasks on a Ray cluster (see the module docstring for ``address``).

    ``jobs``: on a local cluster, the CPUs it gets (default: this machine's); on an existing
    cluster, the tasks in flight at once (default: all, the cluster schedules them).
    ``max_retries``: how often a task whose worker died is run again."""

    name = "ray"

    def __init__(self, address: str = "auto", jobs: int | None = None, *,
                 allow_non_loopback: bool = False, max_retries: int = 3) -> None:
        self.address = address
        self.jobs = jobs
        self.allow_non_loopback = allow_non_loopback
        self.max_retries = max_retries
        self._started = False
        self._ray = self._connect()

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r})"

    def _connect(self) -> Any:
        # the cluster address asked for: explicit, or RAY_ADDRESS under "auto"; None: none
        target = (os.environ.get("RAY_ADDRESS") or None if self.address == "auto"
                  else None if self.address == "local" else self.address)
        if target is not None:
            check_host(_host_port(target)[0], f"--ray {target}", self.allow_non_loopback)
        if self.address == "local":
            prefer_loopback()
        ray = import_ray()
        if ray.is_initialized():
            return ray   # this process is connected already (e.g. by a test fixture)
        if self.address == "local":
            self._start_local(ray)
        elif target is not None:
            _check_reachable(target)
            try:
                ray.init(address=target, configure_logging=False)
            except ConnectionError as exc:
                raise InputError(f"--ray {target}: no Ray cluster reachable ({exc})") from None
        else:
            try:
                ray.init(address="auto", configure_logging=False)
            except ConnectionError:
                log.info("no running Ray cluster found; starting one on 127.0.0.1")
                self._start_local(ray)
        self._check_nodes(ray)
        return ray

    def _start_local(self, ray: Any) -> None:
        prefer_loopback()
        ray.init(address="local", num_cpus=self.jobs, include_dashboard=False,
                 configure_logging=False)
        self._started = True

    def _check_nodes(self, ray: Any) -> None:
        """Refuse a cluster with a node off the loopback interface (unless allowed)."""
        if self.allow_non_loopback:
            return
        for node in ray.nodes():
            host = str(node.get("NodeManagerAddress", ""))
            if node.get("Alive") and not is_loopback(host):
                ray.shutdown()
                check_host(host, f"--ray {self.address}: cluster node", False)

    def _run(self, fn: Callable[[Any], Any], tasks: list[tuple[str, Any]]
             ) -> Iterator[tuple[str, Outcome]]:
        ray = self._ray
        remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(run_task)
        payload = ray.put(fn)   # one copy in the object store; workers read it zero-copy
        limit = len(tasks) if self.jobs is None or self._started else int(self.jobs)
        queue = iter(tasks)
        running: dict[Any, str] = {}

        def submit() -> None:
            for key, item in queue:
                running[remote.remote(payload, key, item)] = key
                if len(running) >= limit:
                    return

        submit()
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                key = running.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as exc:  # the worker died more often than max_retries
                    outcome = (False, TaskFailure(key, type(exc).__name__,
                                                  str(exc).strip().splitlines()[0]))
                yield key, outcome
            submit()

    def close(self) -> None:
        """Shut down the cluster this executor started (a cluster it joined keeps running)."""
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False
