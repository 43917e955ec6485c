"""The shared executor's local backend: task order, failures kept per key, a dead worker's
tasks run again, the same results in this process and in a pool, and one-line CLI errors
(Ray missing, a cluster off the loopback interface, a bad --jobs)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from functools import partial
from pathlib import Path

import pytest

from kestrel.cli import InputError
from kestrel.executor import SweepError, make_executor
from kestrel.executor.base import SweepInputError
from kestrel.executor.local import LocalExecutor


def _square_late(delays: dict[int, float], x: int) -> int:
    time.sleep(delays.get(x, 0.0))
    return x * x


def _fails_on(bad: set[int], x: int) -> int:
    if x in bad:
        if x < 0:
            raise InputError(f"item {x} is bad input")
        raise ZeroDivisionError(f"item {x} divides by zero")
    return x + 100


def _dies_once(marker_dir: str, x: int) -> tuple[int, int]:
    """The first run of item 2 kills its own worker; its rerun (and every other item) returns
    (item, pid)."""
    marker = Path(marker_dir) / "died"
    if x == 2 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return x, os.getpid()


def _always_dies(x: int) -> int:
    if x == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.2)   # the other tasks are still running when the pool breaks
    return x


@pytest.mark.parametrize("jobs", [1, 2])
def test_results_come_in_task_order_and_progress_sees_every_key(jobs: int) -> None:
    # item 0 is the slowest: with two workers it finishes last
    tasks = {f"x={x}": x for x in range(5)}
    seen: list[str] = []
    finished: list[str] = []

    def bar(keys, total):
        assert total == 5
        for k in keys:
            seen.append(k)
            yield k

    res = make_executor(jobs=jobs).map(partial(_square_late, {0: 0.6}), tasks, progress=bar,
                                       on_result=lambda k, v: finished.append(k))
    assert res.ok and res.values() == [0, 1, 4, 9, 16]
    assert sorted(seen) == sorted(tasks) and seen == finished
    if jobs == 2:
        assert seen[-1] == "x=0"   # finished last, still first in the results


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_failed_task_is_named_and_the_others_are_kept(jobs: int) -> None:
    res = make_executor(jobs=jobs).map(partial(_fails_on, {3}), {f"seed {x}": x
                                                                 for x in range(5)})
    assert not res.ok and list(res.failures) == ["seed 3"]
    assert res.done == {f"seed {x}": x + 100 for x in (0, 1, 2, 4)}
    f = res.failures["seed 3"]
    assert f.error == "ZeroDivisionError" and "_fails_on" in f.traceback and not f.expected
    with pytest.raises(SweepError) as exc:
        res.values()
    msg = str(exc.value)
    assert "'seed 3'" in msg and "divides by zero" in msg and "4 of 5 tasks done" in msg
    assert not isinstance(exc.value, InputError)   # a bug keeps its traceback
    assert exc.value.result is res


def test_bad_input_in_a_task_is_a_one_line_input_error() -> None:
    res = LocalExecutor(2).map(partial(_fails_on, {-1, -2}), {"fold a": -1, "fold b": 1,
                                                              "fold c": -2})
    with pytest.raises(SweepInputError) as exc:
        res.values()
    assert isinstance(exc.value, InputError) and "\n" not in str(exc.value)
    assert "2 tasks failed ('fold a', 'fold c')" in str(exc.value)


def test_a_killed_pool_worker_is_replaced_and_its_task_run_again(tmp_path: Path) -> None:
    res = LocalExecutor(2).map(partial(_dies_once, str(tmp_path)), {f"run {x}": x
                                                                    for x in range(4)})
    assert res.ok, res.failures
    assert [x for x, _ in res.values()] == [0, 1, 2, 3]
    killed = int((tmp_path / "died").read_text())
    assert killed != os.getpid() and res.done["run 2"][1] != killed


def test_a_task_that_always_kills_its_worker_fails_alone() -> None:
    res = LocalExecutor(2, retries=1).map(_always_dies, {f"t{x}": x for x in range(3)})
    assert list(res.failures) == ["t1"] and res.failures["t1"].error == "WorkerDied"
    assert res.done == {"t0": 0, "t2": 2}


def test_a_real_sweep_is_the_same_here_and_in_a_pool() -> None:
    """The chapter-6 cells (seeded by their key) give the same JSON one after another in this
    process and on two pool workers."""
    from ground.batch.srm.search import SearchConfig
    from harness.experiments.ch6_domains import Scale, get_domain
    from harness.experiments.ch6_srm import Learners, run_experiment

    scale = Scale((10, 20), 2, 2, SearchConfig(n_restarts=2, n_local=1, local_rounds=1,
                                               local_moves=2, sup_rounds=1, sup_moves=2))

    def run(jobs: int) -> str:
        out = run_experiment(get_domain("toy1d"), scale, Learners(), seed=5,
                             executor=LocalExecutor(jobs))
        for c in out["cells"]:
            c.pop("seconds")
        return json.dumps(out)

    assert run(1) == run(2)


def _srm_cli(capsys, *extra: str) -> tuple[int, str]:
    from harness.cli import main

    rc = main(["srm", "toy1d", "--quick", "--sizes", "10", "--trials", "2", "--json",
               os.devnull, *extra])
    return rc, capsys.readouterr().err


def test_ray_asked_for_but_not_installed_is_one_line_naming_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)   # `import ray` raises ImportError
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    rc, err = _srm_cli(capsys, "--ray", "auto")
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "pip install 'kestrel[fleet]'" in err and "Traceback" not in err
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")   # honoured without --ray
    rc, err = _srm_cli(capsys)
    assert rc == 2 and "kestrel[fleet]" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(InputError, match="kestrel\\[fleet\\]"):
        make_executor(ray="local")


def test_a_cluster_off_loopback_and_a_bad_jobs_are_refused(monkeypatch, capsys) -> None:
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    rc, err = _srm_cli(capsys, "--ray", "10.0.0.7:6379")   # refused before any connection
    assert rc == 2 and "--allow-non-loopback" in err and len(err.strip().splitlines()) == 1
    rc, err = _srm_cli(capsys, "--jobs", "0")
    assert rc == 2 and "--jobs must be >= 1" in err and len(err.strip().splitlines()) == 1


def test_the_default_executor_imports_no_ray() -> None:
    """A fresh interpreter building the default executor never imports Ray."""
    import subprocess

    code = ("import sys; from kestrel.executor import make_executor; "
            "make_executor(jobs=2).map(abs, {'a': -1}); print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "False"


def test_keys_must_be_strings_and_jobs_positive() -> None:
    with pytest.raises(TypeError):
        make_executor().map(abs, {1: -1})
    with pytest.raises(InputError, match="--jobs must be >= 1"):
        make_executor(jobs=0)


def test_a_cluster_address_nobody_answers_is_one_line_at_once() -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'kestrel[fleet]')")
    import socket

    with socket.socket() as s:   # a loopback port with no listener
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(InputError, match=f"127.0.0.1:{port}: no Ray cluster answers there"):
        make_executor(ray=f"127.0.0.1:{port}")
    assert time.monotonic() - t0 < 10   # Ray alone would retry for minutes
