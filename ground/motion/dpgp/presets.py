"""Named DPGP configurations (:data:`PRESETS`) and dotted-name overrides.

A preset is a documented set of overrides of :class:`~ground.motion.dpgp.DPGP`'s defaults.
:meth:`DPGP.from_preset` builds a model from one; every results JSON that a preset produced
records its name. Overrides are written with the constructor's names, dotted for the grouped
options (:mod:`ground.motion.dpgp.options`): ``dt``, ``sampler.n_sweeps``,
``sampler.n_split_merge``, ``kernel.track_effect``, ``prediction.history_points``, …
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ground.motion.dpgp.options import (
    DEFAULT_APPROXIMATIONS,
    DEFAULT_KERNEL,
    DEFAULT_PREDICTION,
    DEFAULT_SAMPLER,
    GROUPS,
)

#: the DPGP constructor's scalar parameters that ``--dpgp`` and presets may set, with their
#: defaults (``alpha_prior``, ``hyper_prior`` and ``random_state`` have their own flags)
TOP_LEVEL: dict[str, Any] = {"dt": "auto"}
_DEFAULT_GROUPS = {"kernel": DEFAULT_KERNEL, "sampler": DEFAULT_SAMPLER,
                   "approximations": DEFAULT_APPROXIMATIONS, "prediction": DEFAULT_PREDICTION}


@dataclass(frozen=True)
class Preset:
    """A named DPGP configuration: ``overrides`` (dotted names) of the defaults, and why."""

    name: str
    description: str
    overrides: Mapping[str, Any] = field(default_factory=dict)


PRESETS: dict[str, Preset] = {
    "default": Preset(
        "default",
        "The constructor's defaults: per-trajectory flow deviation ρ = 0.01 with 10 "
        "split–merge moves per sweep, chosen for batch clustering (docs/results/ch3.md)."),
    "mission": Preset(
        "mission",
        "The configuration the planner's online model uses in missions: ρ = 0.04 and the "
        "thesis's plain Gibbs sweeps. In missions the model learns one partially observed "
        "track per episode and refits every few episodes; the larger ρ lets a one-pattern "
        "world stay one pattern from the first episodes, and plain Gibbs keeps every refit "
        "cheap (no split–merge moves). With a handful of patterns the exact Gibbs step costs "
        "no more than the Metropolis–Hastings one, and every changed pattern is refitted.",
        {"kernel.track_effect": 0.04, "sampler.n_split_merge": 0,
         "sampler.assignment": "gibbs", "sampler.refit_change": 0.0}),
}


def option_defaults() -> dict[str, Any]:
    """Every name an override may set (dotted for grouped options) → its default."""
    out = dict(TOP_LEVEL)
    for group, default in _DEFAULT_GROUPS.items():
        for f in dataclasses.fields(default):
            out[f"{group}.{f.name}"] = getattr(default, f.name)
    return out


def canonical_name(key: str) -> str:
    """The dotted name of an option: ``key`` itself, or for a bare field name of a group
    (``track_effect``) the one group option of that name (``kernel.track_effect``; every
    field name is unique across the groups). ``ValueError`` if there is none."""
    known = option_defaults()
    if key in known:
        return key
    matches = [k for k in known if k.partition(".")[2] == key]
    if len(matches) == 1:
        return matches[0]
    raise ValueError(f"unknown DPGP option {key!r} (known: {', '.join(sorted(known))})")


def apply_overrides(overrides: Mapping[str, Any] | None,
                    base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """DPGP constructor arguments: ``base`` (constructor arguments, e.g. ``{"kernel":
    KernelOptions(...)}``) with ``overrides`` applied (dotted names, or bare field names,
    :func:`canonical_name`; later entries win). ``ValueError`` on an unknown name or an
    invalid value (the option classes validate)."""
    out = dict(base or {})
    grouped: dict[str, dict[str, Any]] = {}
    for key, value in (overrides or {}).items():
        group, dot, name = canonical_name(key).partition(".")
        if dot:
            grouped.setdefault(group, {})[name] = value
        else:
            out[key] = value
    for group, changes in grouped.items():
        current = out.get(group) or _DEFAULT_GROUPS[group]
        if not isinstance(current, GROUPS[group]):
            raise ValueError(f"{group} must be a {GROUPS[group].__name__}")
        out[group] = dataclasses.replace(current, **changes)
    return out


def preset_params(name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Constructor arguments of preset ``name`` with ``overrides`` (dotted names) on top."""
    if name not in PRESETS:
        raise ValueError(f"unknown DPGP preset {name!r} (known: {', '.join(PRESETS)})")
    merged = {**PRESETS[name].overrides, **(overrides or {})}
    return apply_overrides(merged)
