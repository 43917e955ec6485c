"""Choosing the DP filter on inner packs: the sharpest calibrated one, not the CRPS winner."""

from __future__ import annotations

import math

import pytest

from onboard.health.selection import VariantScore, choose_calibrated


def test_crps_winner_that_under_covers_is_not_chosen() -> None:
    table = [VariantScore("hmm_0.9", 40.0, 0.61, 0.55),      # sharpest, far too narrow
             VariantScore("hmm_0.99", 42.0, 0.86, 0.79),     # covers overall, not near death
             VariantScore("hmm_0.997", 43.0, 0.90, 0.88),    # calibrated, lowest CRPS of those
             VariantScore("hmm_0.999", 45.0, 0.92, 0.91)]    # calibrated, wider
    assert min(table, key=lambda s: s.crps).name == "hmm_0.9"
    assert choose_calibrated(table) == "hmm_0.997"
    # the CRPS decides among calibrated candidates
    assert choose_calibrated(table[:2] + [VariantScore("hmm_0.999", 42.5, 0.92, 0.91)]) \
        == "hmm_0.999"


def test_over_coverage_is_not_calibrated_either() -> None:
    table = [VariantScore("a", 50.0, 0.99, 0.97), VariantScore("b", 51.0, 0.94, 0.93)]
    assert choose_calibrated(table) == "b"


def test_none_calibrated_takes_the_closest_to_nominal() -> None:
    table = [VariantScore("a", 40.0, 0.70, 0.60),   # gap 0.30
             VariantScore("b", 44.0, 0.83, 0.80),   # gap 0.10
             VariantScore("c", 41.0, 0.99, 0.99)]   # gap 0.09 (wide, but nearer nominal)
    assert choose_calibrated(table) == "c"
    tie = [VariantScore("x", 44.0, 0.80, 0.80), VariantScore("y", 43.0, 0.80, 1.0)]
    assert choose_calibrated(tie) == "y"            # equal gaps: the lower CRPS


def test_no_cycle_near_death_uses_overall_coverage_only() -> None:
    table = [VariantScore("a", 40.0, 0.80, math.nan), VariantScore("b", 45.0, 0.88, math.nan)]
    assert choose_calibrated(table) == "b"
    with pytest.raises(ValueError):
        choose_calibrated([])
