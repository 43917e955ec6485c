"""``--dpgp KEY=VALUE`` command-line overrides of :class:`~ground.motion.dpgp.DPGP` parameters.

Every CLI that builds a DPGP (``ground train``, ``predict-eval``, ``clusters``, ``mission``)
accepts repeated ``--dpgp KEY=VALUE`` items. ``KEY`` is a constructor parameter of
:class:`~ground.motion.dpgp.DPGP` with a scalar default (int, float, bool, str or None);
``VALUE`` is parsed to the type of that default (booleans: 1/0, true/false, yes/no, on/off;
``none`` for parameters whose default is None). The combination is then validated by the
constructor itself, so a bad value gives the model's own one-line message.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable

from kestrel.cli import InputError

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}
# parameters with non-scalar values or set by their own flags
_EXCLUDED = {"alpha_prior", "hyper_prior", "random_state"}


def _scalar_params() -> dict[str, object]:
    from ground.motion.dpgp import DPGP

    sig = inspect.signature(DPGP.__init__)
    return {n: p.default for n, p in sig.parameters.items()
            if n != "self" and n not in _EXCLUDED
            and (p.default is None or isinstance(p.default, (bool, int, float, str)))}


def _coerce(key: str, text: str, default: object) -> object:
    t = text.strip()
    if default is None:
        if t.lower() == "none":
            return None
        try:
            return float(t)
        except ValueError:
            raise InputError(f"--dpgp {key}: expected a number or none, got {text!r}") from None
    if isinstance(default, bool):
        if t.lower() in _TRUE:
            return True
        if t.lower() in _FALSE:
            return False
        raise InputError(f"--dpgp {key}: expected a boolean (1/0, true/false), got {text!r}")
    try:
        if isinstance(default, int):
            return int(t)
        if isinstance(default, float):
            return float(t)
    except ValueError:
        kind = "an integer" if isinstance(default, int) else "a number"
        raise InputError(f"--dpgp {key}: expected {kind}, got {text!r}") from None
    return t


def parse_dpgp_options(items: Iterable[str] | None) -> dict:
    """``["track_effect=0", "normalise_speed=1"]`` → ``{"track_effect": 0.0, ...}``; raises
    :class:`InputError` (one line) on unknown keys, malformed items or invalid values."""
    params = _scalar_params()
    out: dict = {}
    for item in items or []:
        for part in (p for p in item.split(",") if p.strip()):
            key, sep, value = part.partition("=")
            key = key.strip()
            if not sep:
                raise InputError(f"--dpgp {part!r}: expected KEY=VALUE")
            if key not in params:
                raise InputError(f"--dpgp: unknown DPGP parameter {key!r} (known: "
                                 f"{', '.join(sorted(params))})")
            out[key] = _coerce(key, value, params[key])
    if out:
        from ground.motion.dpgp import DPGP

        try:
            DPGP(**out)
        except ValueError as exc:
            raise InputError(f"--dpgp: {exc}") from None
    return out


def add_dpgp_argument(parser) -> None:
    """Add the repeatable ``--dpgp KEY=VALUE`` option to an argparse parser."""
    parser.add_argument("--dpgp", action="append", default=None, metavar="KEY=VALUE",
                        help="DPGP constructor parameter override, repeatable or "
                             "comma-separated (e.g. normalise_speed=1,n_split_merge=10)")
