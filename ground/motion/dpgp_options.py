"""``--dpgp KEY=VALUE`` command-line overrides of :class:`~ground.motion.dpgp.DPGP` settings.

Every CLI that builds a DPGP (``ground train``, ``predict-eval``, ``clusters``, ``mission``)
accepts repeated or comma-separated ``--dpgp KEY=VALUE`` items. ``KEY`` is ``dt`` or a
grouped option, dotted (``sampler.n_split_merge``, ``kernel.track_effect``,
``prediction.history_points``, …; :mod:`ground.motion.dpgp.options`); the bare field name
(``n_split_merge``) is accepted too, as every field name is unique across the groups.
``VALUE`` is parsed to the type of the option's default (booleans: 1/0, true/false, yes/no,
on/off; ``none`` for options whose default is None; ``dt`` takes a number, ``auto`` or
``none``). The combination is validated by the
option classes, so a bad value gives the model's own one-line message. The overrides apply on
top of the command's preset (:data:`ground.motion.dpgp.PRESETS`).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

from kestrel.cli import InputError

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}
#: the type of each option whose default is None
NONE_DEFAULT_TYPES: dict[str, type] = {"dt": float, "prediction.n_nearest": int}


def _number(key: str, t: str, kind: type) -> object:
    try:
        return kind(t)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise InputError(f"--dpgp {key}: expected {what}, got {t!r}") from None


def _coerce(key: str, text: str, default: object) -> object:
    t = text.strip()
    if key == "dt":   # "auto" (the default), none (raw fixes) or a step in seconds
        if t.lower() in ("auto", "none"):
            return t.lower() if t.lower() == "auto" else None
        return _number(key, t, float)
    if default is None:
        if t.lower() == "none":
            return None
        return _number(key, t, NONE_DEFAULT_TYPES[key])
    if isinstance(default, bool):
        if t.lower() in _TRUE:
            return True
        if t.lower() in _FALSE:
            return False
        raise InputError(f"--dpgp {key}: expected a boolean (1/0, true/false), got {text!r}")
    if isinstance(default, (int, float)):
        return _number(key, t, type(default))
    return t


def parse_dpgp_options(items: Iterable[str] | None) -> dict[str, object]:
    """``["track_effect=0", "sampler.n_split_merge=3"]`` → ``{"kernel.track_effect": 0.0,
    "sampler.n_split_merge": 3}`` (dotted names); raises :class:`InputError` (one line) on
    unknown keys, malformed items or invalid values."""
    # imported when used: building a command's parser must stay free of the model's imports
    from ground.motion.dpgp.presets import apply_overrides, canonical_name, option_defaults

    defaults = option_defaults()
    out: dict[str, object] = {}
    for item in items or []:
        for part in (p for p in item.split(",") if p.strip()):
            key, sep, value = part.partition("=")
            if not sep:
                raise InputError(f"--dpgp {part!r}: expected KEY=VALUE")
            try:
                name = canonical_name(key.strip())
            except ValueError as exc:
                raise InputError(f"--dpgp: {exc}") from None
            out[name] = _coerce(name, value, defaults[name])
    try:
        apply_overrides(out)
    except ValueError as exc:
        raise InputError(f"--dpgp: {exc}") from None
    return out


def add_dpgp_argument(parser: argparse.ArgumentParser) -> None:
    """Add the repeatable ``--dpgp KEY=VALUE`` option to an argparse parser."""
    parser.add_argument(
        "--dpgp", action="append", default=None, metavar="KEY=VALUE",
        help="DPGP setting over the command's preset, repeatable or comma-separated: dt, or "
             "a grouped option by its dotted name (kernel.track_effect, sampler.n_sweeps, "
             "sampler.n_split_merge, approximations.n_max, prediction.history_points, ...; "
             "the bare name also works), e.g. --dpgp dt=20,sampler.n_split_merge=0")
