"""The ground station's episode clock (:class:`ground.link.mission_sync.MissionSync`): which
episode and step a world step at a given simulated time belongs to.

The vehicle ends episode e−1 and starts e at the same instant t0_e, sending SYSTEM_TIME
twice: the first is episode e−1's last step, the repeat is step 0 of episode e."""

from __future__ import annotations

from collections import Counter

import pytest

from ground.link.mission_sync import MissionSync
from kestrel.mission.catalog import mission_for
from kestrel.mission.roster import EpisodeRoster


def _clock(lengths: list[int]) -> MissionSync:
    """A clock whose episodes last ``lengths`` steps (their rosters heard)."""
    config = mission_for("blocks")
    clock = MissionSync(None, config, 0.1, Counter())  # type: ignore[arg-type]
    for e, n in enumerate(lengths):
        # every target in the world for all n steps: the episode lasts n steps
        clock.adopt(EpisodeRoster(e, n, tuple(f"T{i}" for i in range(config.n_targets)),
                                  (0,) * config.n_targets, (n,) * config.n_targets))
    return clock


@pytest.mark.parametrize("current", [0, 1, 2, 3])
def test_boundary_time_without_repeat_is_the_earlier_episodes_last_step(current):
    clock = _clock([5, 7, 4])
    dt = clock.dt_ms
    clock.current = current  # where the search starts must not change the answer
    t1, t2 = 5 * dt, 12 * dt
    assert clock.t0_ms(1) == t1 and clock.t0_ms(2) == t2
    assert clock.episode_of(t1, repeat=False) == (0, 5)
    assert clock.episode_of(t1, repeat=True) == (1, 0)
    assert clock.episode_of(t2, repeat=False) == (1, 7)
    assert clock.episode_of(t2, repeat=True) == (2, 0)
    assert clock.episode_of(t1 + 3 * dt, repeat=False) == (1, 3)
    assert clock.episode_of(0, repeat=False) == (0, 0)


def test_a_repeated_time_fixes_the_next_episodes_start_exactly():
    """A repeat at t makes t the start of the episode the time belongs to + 1, even when the
    search starts in the later episode (the ground joined it already)."""
    clock = _clock([5, 7, 4])
    dt = clock.dt_ms
    clock.set_t0(1, 6 * dt, exact=False)   # a late roster text put episode 1 one step late
    clock.current = 1
    e, _k = clock.episode_of(6 * dt, repeat=False)
    assert e == 0
    clock.set_t0(e + 1, 6 * dt, exact=True)
    assert clock.t0_ms(1) == 6 * dt and 1 in clock.t0_exact
    assert clock.t0_ms(2) == 13 * dt
