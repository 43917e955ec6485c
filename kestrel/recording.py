"""Headless rerun recordings: one helper that every kestrel process uses to log.

A recording is written straight to ``logs/<run>/<name>.rrd`` (never spawns or connects to a
viewer), with a default blueprint so that ``rerun logs/<run>/*.rrd`` opens laid out for
review. Use it as a context manager so that the file is flushed when the work ends::

    with open_recording("2026-12-12T0700", "monitor", blueprint=bp) as rec:
        rec.set_time("sim_time", duration=t)
        rec.log("pack/3/voltage", rr.Scalars(v))
"""

from __future__ import annotations

import os
import re
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from kestrel.cli import InputError

LOGS_ENV = "KESTREL_LOGS"
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def logs_root() -> Path:
    """``$KESTREL_LOGS`` if set, else ``./logs``."""
    return Path(os.environ.get(LOGS_ENV, "logs"))


def _component(kind: str, text: str) -> str:
    """``text`` as one filename-safe path component (characters outside ``A-Za-z0-9._-``
    become ``_``); :class:`InputError` for a name that is empty or only dots (``..`` would
    leave ``logs/``)."""
    safe = _SAFE.sub("_", text)
    if not safe.strip("."):
        raise InputError(f"{kind} name {text!r} is not allowed: it must name a folder "
                         "inside logs/ (letters, digits, '.', '_', '-'; not only dots)")
    return safe


def run_directory(run: str, root: Path | None = None) -> Path:
    """``<root>/<run>``: the run's folder, always directly inside ``root`` (default
    :func:`logs_root`); the run name is made filename-safe, names of only dots are refused."""
    root = logs_root() if root is None else root
    return root / _component("run", run)


def rrd_path(run: str, name: str, root: Path | None = None) -> Path:
    """``<root>/<run>/<name>.rrd`` with both parts made filename-safe (see
    :func:`run_directory`)."""
    return run_directory(run, root) / f"{_component('recording', name)}.rrd"


def default_blueprint() -> rrb.Blueprint:
    """Rerun's automatic layout with the side panels collapsed (a fallback only)."""
    return rrb.Blueprint(auto_layout=True, auto_views=True, collapse_panels=True)


@contextmanager
def open_recording(
    run: str | None = None,
    name: str = "recording",
    *,
    path: str | Path | None = None,
    blueprint: rrb.Blueprint | None = None,
    application_id: str = "kestrel",
) -> Iterator[rr.RecordingStream]:
    """Open a recording that writes to ``path`` (or ``logs/<run>/<name>.rrd``).

    The recording id is derived from the file path, so one path always names one recording.
    The file is flushed and closed when the ``with`` block ends.
    """
    if path is None:
        if run is None:
            raise ValueError("open_recording needs a run name or an explicit path")
        target = rrd_path(run, name)
    else:
        target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(
        application_id=f"{application_id}-{name}",
        recording_id=uuid.uuid5(uuid.NAMESPACE_URL, str(target.resolve())),
        send_properties=True,
    )
    rec.save(target, default_blueprint=blueprint or default_blueprint())
    try:
        yield rec
    finally:
        rec.flush()
        rec.disconnect()
