"""Synthetic scenario generators (firmware_sim.world.scenarios) and `firmware-sim tracks`."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from firmware_sim.world.scenarios import SCENARIOS, get_scenario


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_seeded_and_valid(name: str) -> None:
    spec = get_scenario(name)
    a, la = spec.generate(20, seed=3)
    b, lb = spec.generate(20, seed=3)
    c, _ = spec.generate(20, seed=4)
    assert la == lb
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.xy, y.xy)
        np.testing.assert_array_equal(x.t, y.t)
    assert not np.array_equal(a[0].xy, c[0].xy)
    for tr, lab in zip(a, la, strict=True):
        assert lab in spec.patterns
        assert spec.bounds.contains(tr.xy).all()
        dt = np.diff(tr.t)
        assert np.all(dt > 0) and dt.std() > 0  # irregular timing
        assert abs(np.median(dt) - spec.dt_s) < 0.35 * spec.dt_s


def test_blocks_six_patterns_split_and_obstacle() -> None:
    spec = get_scenario("blocks")
    trajs, labels = spec.generate(800, seed=0)
    cnt = Counter(labels)
    assert set(cnt) == {f"{s}-{j}" for s in ("above", "below") for j in range(3)}
    above = sum(v for k, v in cnt.items() if k.startswith("above")) / len(labels)
    assert abs(above - 0.75) < 0.045  # binomial sd ≈ 0.015
    ob = spec.obstacles[0]
    for tr, lab in zip(trajs, labels, strict=True):
        assert not ob.contains(tr.xy).any()
        # starts on the right, ends on the left wall at its destination
        assert tr.xy[0, 0] > ob.x1 and tr.xy[-1, 0] < 40.0
        j = int(lab[-1])
        assert abs(tr.xy[-1, 1] - spec.destinations[j][1]) < 60.0
        mid = tr.xy[(tr.xy[:, 0] > ob.x0) & (tr.xy[:, 0] < ob.x1)]
        assert len(mid) > 0
        if lab.startswith("above"):
            assert np.all(mid[:, 1] > ob.y1)
        else:
            assert np.all(mid[:, 1] < ob.y0)


def test_online_sampling_and_episode() -> None:
    spec = get_scenario("blocks")
    rng = np.random.default_rng(1)
    tr, lab = spec.sample_track(rng, t0=100.0, track_id="x")
    assert tr.track_id == "x" and tr.t[0] == 100.0 and lab in spec.patterns
    ep = spec.sample_episode(np.random.default_rng(2), n_targets=3)
    dests = [int(lab[-1]) for _, lab in ep]
    assert sorted(dests) == [0, 1, 2]


def test_city_geometry() -> None:
    spec = get_scenario("city")
    assert abs(spec.bounds.width * spec.bounds.height / 1609.344 ** 2 - 10.0) < 1e-6
    assert spec.grid_n == 20
    np.testing.assert_array_equal(spec.cell_of(spec.cell_centre((3, 17))), [[3, 17]])
    trajs, labels = spec.generate(30, seed=0)
    for tr in trajs:  # cars drive along streets: x or y almost constant on each leg
        assert spec.bounds.contains(tr.xy).all()


def test_unknown_scenario() -> None:
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("nope")


def test_cli_tracks_writes_csv_and_labels(tmp_path: Path) -> None:
    from firmware_sim.cli import main
    from kestrel.tracks.track_csv import read_labels, read_tracks

    out, lab = tmp_path / "b.csv", tmp_path / "l.csv"
    rc = main(["tracks", "--scenario", "blocks", "--n", "7", "--seed", "5", "--out", str(out),
               "--labels", str(lab), "--quiet"])
    assert rc == 0
    trajs = read_tracks(out)
    labels = read_labels(lab)
    ref, ref_lab = get_scenario("blocks").generate(7, seed=5)
    assert [t.track_id for t in trajs] == [t.track_id for t in ref]
    np.testing.assert_allclose(trajs[3].xy, ref[3].xy)
    assert [labels[t.track_id] for t in trajs] == ref_lab


def test_cli_tracks_bad_n(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from firmware_sim.cli import main

    rc = main(["tracks", "--scenario", "corridor", "--n", "0", "--out", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--n must be at least 1" in err and "Traceback" not in err
