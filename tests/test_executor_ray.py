"""The Ray backend on a private local cluster bound to 127.0.0.1: nothing listens off the
loopback interface, a real sweep gives the local pool's bytes, a failed task is named while
the others are kept, and a worker killed mid-sweep has its task retried.

One cluster for the module (Ray takes seconds to start); skipped only where Ray is not
installed (``pip install 'kestrel[fleet]'``)."""

from __future__ import annotations

import ipaddress
import json
import os
import signal
import sys
import threading
import time
from functools import partial
from pathlib import Path

import pytest

pytest.importorskip("ray", reason="Ray is not installed (pip install 'kestrel[fleet]')")

from kestrel.executor import SweepError, make_executor  # noqa: E402
from kestrel.executor.local import LocalExecutor  # noqa: E402
from kestrel.executor.ray_backend import LOCAL_ONLY_ENV  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    import ray

    if ray.is_initialized():
        pytest.fail("this process is connected to a Ray cluster already")
    # the test functions below travel by value: Ray's workers do not import test modules
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ex = make_executor(jobs=2, ray="local")
    yield ex
    ex.close()
    assert not ray.is_initialized()


def _descendants(root: int) -> set[int]:
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            parent[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, grew = {root}, True
    while grew:
        new = {p for p, pp in parent.items() if pp in out} - out
        out |= new
        grew = bool(new)
    return out


def _listening(pids: set[int]) -> list[tuple[str, str, int]]:
    """(protocol, address, pid) of every listening TCP / bound UDP socket of ``pids``."""
    owner = {}
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    owner[link[8:-1]] = pid
        except OSError:
            continue
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for row in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = row.split()
            if f[9] in owner and (proto.startswith("udp") or f[3] == "0A"):   # 0A: LISTEN
                out.append((proto, f[1].split(":")[0], owner[f[9]]))
    return out


def _is_loopback(hex_addr: str) -> bool:
    """A /proc/net address (little-endian 32-bit words) on the loopback interface."""
    raw = b"".join(bytes.fromhex(hex_addr[i:i + 8])[::-1] for i in range(0, len(hex_addr), 8))
    ip = ipaddress.ip_address(raw)
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def test_nothing_listens_off_the_loopback_interface(cluster) -> None:
    import ray

    # Ray takes the node address from the network interface even when asked for 127.0.0.1
    # unless it is told no other node will join (set before Ray was imported)
    for name, value in LOCAL_ONLY_ENV.items():
        assert os.environ[name] == value
    assert [n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]] == ["127.0.0.1"]
    socks = _listening(_descendants(os.getpid()))
    procs = {pid for _, _, pid in socks}
    assert len(socks) >= 4 and len(procs) >= 3, socks   # GCS, raylet, this driver, workers
    assert all(_is_loopback(addr) for _, addr, _ in socks), socks
    assert _is_loopback("0100007F") and not _is_loopback("00000000")   # the reader itself


def test_a_real_sweep_gives_the_local_pools_bytes(cluster) -> None:
    """The chapter-6 cells (seeded by their key) on Ray and on two local processes."""
    from ground.batch.srm import SearchConfig
    from harness.experiments.ch6_domains import Scale, get_domain
    from harness.experiments.ch6_srm import Learners, run_experiment

    scale = Scale((10, 20), 2, 2, SearchConfig(n_restarts=2, n_local=1, local_rounds=1,
                                               local_moves=2, sup_rounds=1, sup_moves=2))

    def run(ex) -> bytes:
        out = run_experiment(get_domain("toy1d"), scale, Learners(), seed=7, executor=ex)
        for c in out["cells"]:
            assert c.pop("seconds") > 0
        return json.dumps(out).encode()

    on_ray = run(cluster)
    assert on_ray == run(LocalExecutor(2))
    assert len(json.loads(on_ray)["cells"]) == 4


def _maybe_fail(x: int) -> tuple[int, int]:
    if x == 2:
        raise ZeroDivisionError("two")
    return x * 10, os.getpid()


def test_a_failed_task_is_named_and_the_others_kept(cluster) -> None:
    keys: list[str] = []
    res = cluster.map(_maybe_fail, {f"seed {x}": x for x in range(4)},
                      progress=lambda it, total: (keys.append(k) or k for k in it))
    assert sorted(keys) == [f"seed {x}" for x in range(4)]
    assert [v for v, _ in (res.done[f"seed {x}"] for x in (0, 1, 3))] == [0, 10, 30]
    assert {pid for _, pid in res.done.values()}.isdisjoint({os.getpid()})   # ran on workers
    with pytest.raises(SweepError, match="'seed 2' failed: ZeroDivisionError: two"):
        res.values()


def _slow_until_killed(tmp: str, x: int) -> tuple[int, str]:
    """Task 1 writes its worker's pid and waits to be killed; run again, it returns."""
    pid_file = Path(tmp) / "victim.pid"
    if x != 1:
        return x, "ok"
    if pid_file.exists():
        return x, "retried"
    pid_file.write_text(str(os.getpid()))
    time.sleep(60)
    return x, "not killed"


def test_a_worker_killed_mid_sweep_has_its_task_retried(cluster, tmp_path: Path) -> None:
    pid_file = tmp_path / "victim.pid"
    killed: list[int] = []

    def killer() -> None:
        end = time.monotonic() + 60
        while not pid_file.exists() and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.1)
        pid = int(pid_file.read_text())
        assert pid != os.getpid()
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    t0 = time.monotonic()
    res = cluster.map(partial(_slow_until_killed, str(tmp_path)), {f"run {x}": x
                                                                   for x in range(4)})
    t.join(5)
    assert killed and res.ok, res.failures
    assert res.values() == [(0, "ok"), (1, "retried"), (2, "ok"), (3, "ok")]
    assert time.monotonic() - t0 < 50   # the killed attempt did not run to its end
