"""Resolve a scenario name into its mission definition (what the ground station calls)."""

from __future__ import annotations

from typing import Any

from kestrel.cli import InputError
from kestrel.mission.definition import MissionConfig, mission_config
from kestrel.mission.replay import PREFIX, read_tracks_csv, replay_config, tracks_path


def mission_for(scenario: str, info: str | None = None, n_targets: int | None = None,
                **overrides: Any) -> MissionConfig:
    """The :class:`MissionConfig` of ``"corridor"|"blocks"|"city"|"tracks:FILE"`` — the one
    the vehicle flying the same scenario uses. ``tracks:FILE`` reads the file.

    Raises :class:`InputError` for an unknown scenario or a bad tracks file."""
    if scenario.startswith(PREFIX):
        path = tracks_path(scenario)
        return replay_config(read_tracks_csv(path), f"{PREFIX}{path.name}", info, n_targets,
                             **overrides)
    try:
        return mission_config(scenario, info, n_targets, **overrides)
    except ValueError as exc:
        raise InputError(str(exc)) from None
