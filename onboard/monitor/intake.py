"""Frame intake: a live python-can bus or a recorded log, as one iterator of ``can.Message``.

The monitor has exactly one code path for frames: whatever the source, it consumes an
``Iterator[can.Message]``, or receive batches of them. :func:`bus_messages` polls a bus
(``kestrel.can.open_bus``) until a stop condition or an idle timeout; :func:`bus_batches`
does the same and hands over everything the bus has buffered at once (one group commit per
batch, :meth:`onboard.monitor.monitor.Monitor.run_batches`); :func:`log_messages` reads a
python-can log file (candump ``.log``, ``.asc``, ``.blf``, ... -- anything ``can.LogReader``
knows) and :func:`batched` cuts any iterator into batches.

Log files are bus input too: a malformed line in a candump ``.log`` is counted and skipped
(:class:`LogStats`), never a crash. Formats whose reader cannot resume after a bad record
(binary ``.blf``) end the replay with an :class:`~kestrel.cli.InputError` that names
the file and how far it got.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from kestrel.cli import InputError

log = logging.getLogger(__name__)

#: Readers that iterate a text file line by line and can resume after a bad line.
_LINE_READERS: tuple[type, ...] = (can.CanutilsLogReader,)


@dataclass
class LogStats:
    """What a log replay read: frames yielded and unreadable records skipped."""

    frames: int = 0
    bad_records: int = 0


def log_messages(path: str | Path, stats: LogStats | None = None) -> Iterator[can.Message]:
    """Yield the frames of a recorded CAN log in file order.

    Parameters
    ----------
    path:
        A log in any format ``can.LogReader`` supports (by suffix; ``.gz`` allowed where
        python-can allows it).
    stats:
        Optional counters, updated as the replay goes.

    Raises
    ------
    InputError
        The file does not exist, has an unknown format, or (for formats that cannot skip a
        bad record) is corrupt.
    """
    stats = stats if stats is not None else LogStats()
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such CAN log file")
    try:
        reader = can.LogReader(p)
    except (ValueError, OSError) as exc:
        raise InputError(f"{p}: cannot read as a CAN log: {exc}") from None
    resumable = isinstance(reader, _LINE_READERS)
    with reader:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - any parse failure is a bad record
                stats.bad_records += 1
                if not resumable:
                    raise InputError(
                        f"{p}: corrupt CAN log after {stats.frames} frames: {exc}"
                    ) from None
                if stats.bad_records <= 10:
                    log.warning("%s: skipped unreadable record after frame %d: %s",
                                p, stats.frames, exc)
                it = iter(reader)  # the line reader resumes at the next line of the file
                continue
            stats.frames += 1
            yield msg


def bus_messages(
    bus: can.BusABC,
    *,
    stop: Callable[[], bool] | None = None,
    idle_timeout: float | None = None,
    poll_s: float = 0.05,
) -> Iterator[can.Message]:
    """Yield frames received on ``bus`` until ``stop()`` is true or the bus is idle too long.

    ``idle_timeout`` is wall-clock seconds without any frame (an operational limit, it never
    affects results); ``None`` waits forever. ``stop`` is checked between receives, at least
    every ``poll_s`` seconds. (One-frame receive batches of :func:`bus_batches`.)
    """
    for batch in bus_batches(bus, stop=stop, idle_timeout=idle_timeout, poll_s=poll_s,
                             max_batch=1):
        yield batch[0]


def _recv(bus: can.BusABC, timeout: float) -> can.Message | None:
    try:
        return bus.recv(timeout=timeout)
    except (can.CanError, OSError) as exc:  # a flaky transport must not end monitoring
        log.warning("bus receive error: %s", exc)
        time.sleep(timeout)
        return None


MAX_BATCH = 4096
"""Frames per receive batch at most (kestrel's choice: bounds the latency of a batch's first
frame when the bus is flooded)."""


def bus_batches(
    bus: can.BusABC,
    *,
    stop: Callable[[], bool] | None = None,
    idle_timeout: float | None = None,
    poll_s: float = 0.05,
    max_batch: int = MAX_BATCH,
) -> Iterator[list[can.Message]]:
    """Yield receive batches from ``bus``: wait (``poll_s`` at a time) for a frame, then take
    every frame already buffered (``recv(timeout=0)``) up to ``max_batch``. Stops like
    :func:`bus_messages` (the idle time counts from when the consumer asks for the next
    batch, so a long batch never looks like an idle bus)."""
    last = time.monotonic()
    while stop is None or not stop():
        msg = _recv(bus, poll_s)
        if msg is None:
            if idle_timeout is not None and time.monotonic() - last >= idle_timeout:
                return
            continue
        batch = [msg]
        while len(batch) < max_batch and (more := _recv(bus, 0.0)) is not None:
            batch.append(more)
        yield batch
        last = time.monotonic()  # idle from when the consumer is ready again


def batched(messages: Iterable[can.Message], size: int = 512) -> Iterator[list[can.Message]]:
    """``messages`` in lists of ``size`` (the last one shorter): a log replay in batches."""
    batch: list[can.Message] = []
    for m in messages:
        batch.append(m)
        if len(batch) >= size:
            yield batch
            batch = []
    if batch:
        yield batch
