"""The onboard monitor: bus frames in, health frames and replacement alerts out.

Per frame (O(1)): validate and decode with :class:`kestrel.can.FrameCodec` (corruption, loss,
duplicates and out-of-range values are counted there and the frame dropped), pair
PackTiming + PackTelemetry into a sample (:class:`~onboard.monitor.segmenter.SamplePairer`),
feed the pack's :class:`~onboard.monitor.segmenter.RestSegmenter` and advance the simulated
clock that paces the heartbeat.

Per completed cooling rest (the heavy work, once per cycle): the pack's remaining-life tracker
(thesis §4.1.2, eq. 4.10: the behaviour posterior of eqs. 4.7-4.8 mixes the per-behaviour
life distributions of eq. 4.9, shifted by -1 per observed cycle) is updated; what the cycle
adds is journaled (:mod:`onboard.monitor.state` describes the crash-consistency protocol);
PackHealth + PackLife are sent; and, the first time ``P(remaining < w) >= p``, a
ReplacementAlert.

A rack: every pack on the bus is tracked, keyed by ``256 * shelf + PackId`` (the shelf is the
DAQ node that sent the frame, ``kestrel.dbc``); the outputs carry both. Frames are handled in
receive batches (:meth:`Monitor.run_batches`, :func:`~onboard.monitor.intake.bus_batches`):
everything the bus has buffered is processed, the cycles it completes are made durable by
one commit, then their frames are sent -- so the flush cost is shared by every cycle of the
batch whatever the number of packs.

A rejected rest (too few samples, a gap, a missed start, too long) is not classified, but it
still counts as elapsed life: the tracker shifts its distribution by the cycle-number
difference at the next accepted rest. Cycles at or below a pack's last persisted cycle are
ignored (a replay or re-stream after a restart), so each cycle is applied exactly once.

Time is simulated time only: the rest's time axis is ``PhaseTime`` from the payload, and the
heartbeat/uptime clock advances by the ``PhaseTime`` increments of the packs on the bus (the
largest per-pack elapsed time), so a live run and a replay of its log give identical results
whatever the transport does to receive timestamps.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import can

from kestrel.can import FrameCodec
from onboard.monitor.outputs import (
    HealthReport,
    alert_frame,
    health_frames,
    heartbeat_frame,
    status_frame,
)
from onboard.monitor.pack import (
    AlertEvent,
    LifeTracker,
    MonitorHooks,
    MonitorSettings,
    PackRuntime,
)
from onboard.monitor.segmenter import (
    PHASE_DEAD,
    CompletedRest,
    RestSegmenter,
    Sample,
    SamplePairer,
    SegmenterConfig,
)
from onboard.monitor.state import (
    SMALL_STATE_BYTES,
    StateStore,
    TrackerIO,
    pack_index,
    tracker_input,
)

log = logging.getLogger(__name__)

DROP_REPORT_EVERY = 1000
"""Dropped frames between two summary lines in the log (kestrel's choice)."""


class Monitor:
    """Embedded-style battery monitor for every pack on one bus.

    Parameters
    ----------
    model:
        A trained ``onboard.health.dpmixture.CoolingBehaviourModel``.
    bus_out:
        Where health/alert/heartbeat frames go (``None``: computed, not sent).
    state_dir:
        Directory of per-pack state files; existing state is resumed (see
        :mod:`onboard.monitor.state`). ``None``: nothing persists.
    rrd:
        Path of a rerun recording to write (per-cycle curves, life band, alerts), an open
        ``rr.RecordingStream``, or ``None``.
    settings:
        What the monitor decides and how it persists (:class:`MonitorSettings`).
    hooks:
        Tracker construction and the callbacks (:class:`MonitorHooks`).
    codec:
        The frame codec of the bus (a fresh :class:`kestrel.can.FrameCodec` by default).
    """

    def __init__(
        self,
        model: Any,
        bus_out: can.BusABC | None = None,
        *,
        settings: MonitorSettings | None = None,
        hooks: MonitorHooks | None = None,
        state_dir: str | Path | None = None,
        rrd: Any = None,
        codec: FrameCodec | None = None,
    ) -> None:
        settings = settings or MonitorSettings()
        hooks = hooks or MonitorHooks()
        threshold_w, alert_probability = settings.threshold_w, settings.alert_probability
        model_id, segmenter = settings.model_id, settings.segmenter
        heartbeat, durability = settings.heartbeat, settings.durability
        tracker_factory, tracker_loader = hooks.tracker_factory, hooks.tracker_loader
        on_alert, on_health = hooks.on_alert, hooks.on_health
        if not (math.isfinite(threshold_w) and threshold_w > 0):
            raise ValueError(f"threshold_w must be a finite number > 0, got {threshold_w}")
        if not (0.0 < alert_probability <= 1.0):
            raise ValueError(f"alert_probability must be in (0, 1], got {alert_probability}")
        self.model = model
        self.bus_out = bus_out
        self.threshold_w = float(threshold_w)
        self.alert_probability = float(alert_probability)
        self.model_id = model_id
        self.seg_cfg = segmenter or SegmenterConfig()
        self.codec = codec or FrameCodec()
        self.out_codec = FrameCodec(self.codec.dbc_path)
        self.pairer = SamplePairer()
        self.packs: dict[int, PackRuntime] = {}
        self.alerts: list[AlertEvent] = []
        self.on_alert = on_alert
        self.on_health = on_health
        self.heartbeat = heartbeat
        self.ok_by_kind: Counter[str] = Counter()
        self.heartbeats = 0
        self.frames_sent = 0
        self.send_errors = 0
        self.uptime_s = 0.0
        self._next_hb = 0.0
        self._drops_reported = 0
        self._bad_at_hb = 0
        self._missed_total = 0  # over all packs, for MonitorStatus
        self._rejected_total = 0
        self._settings = {
            "model_id": model_id,
            "threshold_w": self.threshold_w,
            "alert_probability": self.alert_probability,
        }
        if tracker_factory is None or tracker_loader is None:
            from onboard.health.life import RemainingLifeTracker

            def _factory() -> LifeTracker:
                return RemainingLifeTracker(model, threshold_w=self.threshold_w,
                                            alert_probability=self.alert_probability)

            def _loader(st: dict[str, Any]) -> LifeTracker:
                return RemainingLifeTracker.from_state(model, st)

            tracker_factory = tracker_factory or _factory
            tracker_loader = tracker_loader or _loader
        self._new_tracker = tracker_factory
        self._load_tracker = tracker_loader
        self.failpoint: Callable[[str, int, int], None] | None = None
        self._out: list[can.Message] = []
        # packs whose alert is due, with the timestamp of the cycle that raised it
        self._alert_due: dict[int, tuple[PackRuntime, float]] = {}
        self.store = StateStore(state_dir, durability) if state_dir is not None else None
        self._rerun, self._own_rerun = _open_rerun(rrd, model)
        if self.store is not None:
            self._resume(*self._load_all(self.store))

    def _load_all(self, store: StateStore) -> tuple[dict[int, dict[str, Any]], dict[int, Any]]:
        from kestrel.cli import InputError

        def load(st: dict[str, Any]) -> LifeTracker:
            try:
                return self._load_tracker(st)
            except InputError:
                raise
            except Exception as exc:  # noqa: BLE001 - any restore failure is a bad state
                raise InputError(f"cannot restore tracker state: {exc}") from None

        return store.load_all(TrackerIO(self._new_tracker, load))

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Monitor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Flush the rerun recording (if the monitor opened it)."""
        self.flush()
        if self.store is not None:
            self.store.close()
        if self._rerun is not None and self._own_rerun:
            self._rerun.close()
        self._rerun = None

    def _resume(self, states: dict[int, dict[str, Any]], live: dict[int, Any]) -> None:
        from kestrel.cli import InputError

        for pid, st in states.items():
            where = self.store.where(pid) if self.store else pid
            for key, want in self._settings.items():
                if key in st and st[key] != want:
                    raise InputError(f"{where}: state was written with {key}={st[key]!r}, "
                                     f"this run uses {want!r} (use another --state dir)")
            pr = self._pack(pid)
            pr.tracker = live.get(pid)
            pr.small = pid not in live
            if pr.tracker is None:
                try:
                    pr.tracker = self._load_tracker(st["tracker"])
                except Exception as exc:  # noqa: BLE001 - any restore failure is a bad state
                    raise InputError(f"{where}: cannot restore tracker state: {exc}") from None
            pr.last_cycle = int(st["last_cycle"])
            pr.cycles_processed = int(st.get("cycles_processed", 0))
            pr.cycles_missed = int(st.get("cycles_missed", 0))
            self._missed_total += pr.cycles_missed
            pr.last_seen_cycle = max(pr.last_cycle, int(st.get("last_seen_cycle", -1)))
            lh = st.get("last_health")
            pr.last_health = HealthReport(**lh) if lh else None
            al = st["alert"]
            pr.alert_status = str(al.get("status", "none"))
            pr.alert_cycle = al.get("cycle")
            pr.alert_prob = al.get("prob")
            pr.dead = bool(st.get("dead", False))
        # Re-broadcast each pack's last health (at-least-once) and finish pending alerts.
        for pr in self.packs.values():
            if pr.last_health is not None:
                self._send(health_frames(self.out_codec, pr.last_health, timestamp=0.0,
                                         missed=pr.cycles_missed))
            if pr.alert_status == "pending":
                self._alert_due.setdefault(pr.pack_id, (pr, 0.0))
        self.flush(resent=True)

    # ------------------------------------------------------------------ per frame
    def process(self, msg: can.Message) -> None:
        """Handle one received frame (never raises on bad bus input); its state is durable
        and its frames sent when this returns."""
        self._process_one(msg)
        self.flush()

    def process_batch(self, msgs: Iterable[can.Message]) -> None:
        """Handle a receive batch with one group commit: the state of every cycle the batch
        completes is made durable by one flush, then the batch's frames are sent."""
        for msg in msgs:
            self._process_one(msg)
        self.flush()

    def run_batches(
        self,
        batches: Iterable[list[can.Message]],
        *,
        stop: Callable[[], bool] | None = None,
        exit_on_dead: bool = False,
    ) -> dict[str, Any]:
        """Process receive batches (e.g. :func:`~onboard.monitor.intake.bus_batches`) with
        one group commit each, until they end, ``stop()`` is true, or (``exit_on_dead``)
        every pack seen in this run has reported phase 4; returns :meth:`summary`."""
        for batch in batches:
            self.process_batch(batch)
            if stop is not None and stop():
                break
            if exit_on_dead and self.all_dead():
                break
        return self.summary()

    def flush(self, resent: bool = False) -> None:
        """Commit the staged state, then send the frames that depend on it, then the due
        alerts (each recorded as sent right after its frame left)."""
        if not (self._out or self._alert_due or (self.store is not None and self.store.pending)):
            return
        if self.store is not None:
            for pid in self.store.capture_due():  # the running checkpoint's next packs
                self.store.stage(pid, self.packs[pid].state(self._settings))
            self.store.commit()
        self._fail("durable")
        out, self._out = self._out, []
        self._transmit(out)
        due, self._alert_due = self._alert_due, {}
        for pr, ts in due.values():
            self._send_alert(pr, resent, ts)

    def _fail(self, point: str, pack_id: int = -1, cycle: int = -1) -> None:
        if self.failpoint is not None:
            self.failpoint(point, pack_id, cycle)

    def _process_one(self, msg: can.Message) -> None:
        frame = self.codec.decode(msg)
        if frame is None:
            self._report_drops()
            return
        name = frame.name
        self.ok_by_kind[name] += 1
        if name == "PackTiming":
            self.pairer.timing(frame.signals, pack_index(frame.node, frame.signals["PackId"]))
        elif name == "PackTelemetry":
            sample = self.pairer.telemetry(frame.signals,
                                           pack_index(frame.node, frame.signals["PackId"]))
            if sample is not None:
                self._on_sample(sample, frame.timestamp)

    def run(
        self,
        messages: Iterable[can.Message],
        *,
        stop: Callable[[], bool] | None = None,
        exit_on_dead: bool = False,
    ) -> dict[str, Any]:
        """Process ``messages`` one frame at a time (a commit per frame that completes a
        cycle) until they end, ``stop()`` is true, or (``exit_on_dead``) every pack seen in
        this run has reported phase 4; returns :meth:`summary`."""
        return self.run_batches(([m] for m in messages), stop=stop, exit_on_dead=exit_on_dead)

    def all_dead(self) -> bool:
        seen = [p for p in self.packs.values() if p.cycles_this_run or p.dead_this_run
                or p.segmenter.in_rest]
        return bool(seen) and all(p.dead_this_run for p in seen)

    def _pack(self, pid: int) -> PackRuntime:
        pr = self.packs.get(pid)
        if pr is None:
            pr = PackRuntime(pid, RestSegmenter(pid, self.seg_cfg))
            self.packs[pid] = pr
        return pr

    def _on_sample(self, s: Sample, timestamp: float) -> None:
        pr = self._pack(s.pack_id)
        self._advance_clock(pr, s)
        done = pr.segmenter.push(s)
        if done is not None:
            self._on_rest(pr, done, timestamp)
        if s.phase == PHASE_DEAD and not pr.dead_this_run:
            pr.dead_this_run = True
            if not pr.dead:
                pr.dead = True
                self._persist(pr, None)
        if self.heartbeat and self.uptime_s >= self._next_hb:
            self._send_heartbeat(timestamp)

    def _advance_clock(self, pr: PackRuntime, s: Sample) -> None:
        """Simulated seconds of traffic: PhaseTime increments within a phase, plus the time
        into a new phase at its first sample (the first sample of a pack adds nothing)."""
        key = (s.cycle, s.phase)
        if pr.clock_key is None:
            delta = 0.0
        elif key == pr.clock_key and s.phase_time >= pr.clock_last:
            delta = s.phase_time - pr.clock_last
        else:
            delta = s.phase_time
        pr.clock_key = key
        pr.clock_last = s.phase_time
        pr.elapsed_s += delta
        if pr.elapsed_s > self.uptime_s:
            self.uptime_s = pr.elapsed_s

    # ------------------------------------------------------------------ per cycle
    def _on_rest(self, pr: PackRuntime, rest: CompletedRest, timestamp: float) -> None:
        if rest.cycle > pr.last_seen_cycle:
            if pr.last_seen_cycle >= 0 and rest.cycle > pr.last_seen_cycle + 1:
                missed = rest.cycle - pr.last_seen_cycle - 1
                pr.cycles_missed += missed
                self._missed_total += missed
                log.warning("pack %d: %d cycle(s) missed (%d..%d never seen on the bus)",
                            pr.pack_id, missed, pr.last_seen_cycle + 1, rest.cycle - 1)
            pr.last_seen_cycle = rest.cycle
        if not rest.ok:
            pr.rejected[rest.status] += 1
            self._rejected_total += 1
            log.info("pack %d cycle %d: rest rejected (%s, %d samples)", pr.pack_id,
                     rest.cycle, rest.status, rest.n_received)
            if self._rerun is not None:
                self._rerun.log_event(rest.cycle, f"pack {pr.pack_id} cycle {rest.cycle}: "
                                      f"rest rejected ({rest.status}, {rest.n_received} samples)")
            return
        if rest.cycle <= pr.last_cycle:
            pr.repeated += 1  # already processed and persisted (replay after a restart)
            return
        if pr.tracker is None:
            pr.tracker = self._new_tracker()
        est = pr.tracker.update(rest.t, rest.v, rest.e, rest.cycle)
        report = HealthReport(
            pack_id=pr.pack_id,
            cycle=rest.cycle,
            behaviour_id=int(est.behaviour_id),
            median=float(est.median),
            p10=float(est.p10),
            prob_below_w=float(est.prob_below_w),
        )
        pr.last_cycle = rest.cycle
        pr.cycles_processed += 1
        pr.cycles_this_run += 1
        pr.spikes_removed += rest.n_spikes
        pr.last_health = report
        if pr.alert_status == "none" and report.prob_below_w >= self.alert_probability:
            pr.alert_status = "pending"
            pr.alert_cycle = rest.cycle
            pr.alert_prob = report.prob_below_w
        self._persist(pr, tracker_input(pr.tracker, est, rest.t, rest.v, rest.e))
        self._send(health_frames(self.out_codec, report, timestamp=timestamp,
                                 missed=pr.cycles_missed))  # queued: sent after the commit
        if self.on_health is not None:
            self.on_health(report)
        if self._rerun is not None:
            self._rerun.log_cycle(rest, est, report)
        if pr.alert_status == "pending":
            # once per pack: a receive batch may complete further cycles before it is sent
            self._alert_due.setdefault(pr.pack_id, (pr, timestamp))

    def _send_alert(self, pr: PackRuntime, resent: bool, timestamp: float) -> None:
        assert pr.alert_cycle is not None and pr.alert_prob is not None
        ev = AlertEvent(pr.pack_id, int(pr.alert_cycle), float(pr.alert_prob), self.threshold_w,
                        resent)
        self._transmit([alert_frame(self.out_codec, ev.pack_id, ev.cycle, ev.prob,
                                    ev.threshold_w, timestamp=0.0 if resent else timestamp)])
        self._fail("alert_sent", ev.pack_id, ev.cycle)
        self.alerts.append(ev)
        if self.on_alert is not None:
            self.on_alert(ev)
        if self._rerun is not None:
            self._rerun.log_alert(ev)
        pr.alert_status = "sent"
        if self.store is not None and pr.tracker is not None:
            self._persist(pr, None)
            self.store.commit(sync=False)  # survives a kill now, a power cut at the next flush

    def _persist(self, pr: PackRuntime, inp: dict[str, Any] | None) -> None:
        """Stage what changed: a cycle record (the fields and the tracker's input), or the
        full state for a pack without a live full record or with a small tracker state."""
        if self.store is None or pr.tracker is None:
            return
        if pr.small or self.store.needs_full(pr.pack_id):
            size = self.store.stage(pr.pack_id, pr.state(self._settings))
            pr.small = size <= SMALL_STATE_BYTES
        else:
            self.store.stage_cycle(pr.pack_id, pr.fields(self._settings), inp)

    # ------------------------------------------------------------------ output
    def _send(self, msgs: list[can.Message]) -> None:
        """Queue frames; :meth:`flush` sends them once the state they depend on is durable."""
        self._out.extend(msgs)

    def _transmit(self, msgs: list[can.Message]) -> None:
        if self.bus_out is None:
            return
        for m in msgs:
            try:
                self.bus_out.send(m)
                self.frames_sent += 1
            except can.CanError as exc:  # a full/closed bus must not stop monitoring
                self.send_errors += 1
                log.warning("cannot send %s: %s", hex(m.arbitration_id), exc)

    def _report_drops(self) -> None:
        """One WARNING line per DROP_REPORT_EVERY dropped frames with the counts by reason
        (the codec warns about the first few of each kind only; a long flood stays visible
        in a log of bounded length)."""
        st = self.codec.stats
        if st.bad // DROP_REPORT_EVERY > self._drops_reported:
            self._drops_reported = st.bad // DROP_REPORT_EVERY
            log.warning("%d frames dropped so far (%s)", st.bad,
                        ", ".join(f"{k} {getattr(st, k)}" for k in st.FAULTS if getattr(st, k)))

    def _send_heartbeat(self, timestamp: float) -> None:
        bad = self.codec.stats.bad
        self._send([heartbeat_frame(
            self.out_codec, packs=len(self.packs), bad_frames=bad, uptime_s=self.uptime_s,
            degraded=bad > self._bad_at_hb, started=True, timestamp=timestamp)])
        self._send([status_frame(
            self.out_codec, packs=len(self.packs),
            missed=self._missed_total, rejected=self._rejected_total,
            timestamp=timestamp)])
        self._bad_at_hb = bad
        self.heartbeats += 1
        self._next_hb = math.floor(self.uptime_s) + 1.0

    # ------------------------------------------------------------------ report
    def summary(self) -> dict[str, Any]:
        """Counts for the end-of-run report (JSON-safe)."""
        st = self.codec.stats
        bad_by_kind = {k: getattr(st, k) for k in st.FAULTS}
        packs = {}
        for pid, pr in sorted(self.packs.items()):
            packs[str(pid)] = {
                "cycles_processed": pr.cycles_processed,
                "cycles_this_run": pr.cycles_this_run,
                "cycles_missed": pr.cycles_missed,
                "last_cycle": pr.last_cycle,
                "rejected": dict(pr.rejected),
                "repeated": pr.repeated,
                "spikes_removed": pr.spikes_removed,
                "first_alert_cycle": pr.alert_cycle if pr.alert_status != "none" else None,
                "alert_status": pr.alert_status,
                "dead": pr.dead,
                "last_health": None if pr.last_health is None else pr.last_health.as_dict(),
            }
        return {
            "frames": {
                "ok": st.ok,
                "ok_by_kind": dict(sorted(self.ok_by_kind.items())),
                "bad": st.bad,
                "bad_by_kind": bad_by_kind,
                "lost": st.lost,
            },
            "samples": self.pairer.stats.samples,
            "unpaired_timing": self.pairer.stats.unpaired_timing + self.pairer.pending,
            "unpaired_telemetry": self.pairer.stats.unpaired_telemetry,
            "packs": packs,
            "alerts": [{"pack_id": a.pack_id, "cycle": a.cycle, "prob": a.prob,
                        "resent": a.resent} for a in self.alerts],
            "heartbeats": self.heartbeats,
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "uptime_s": self.uptime_s,
            "threshold_w": self.threshold_w,
            "alert_probability": self.alert_probability,
        }


def _open_rerun(rrd: Any, model: Any) -> tuple[Any, bool]:
    if rrd is None:
        return None, False
    from onboard.monitor.rerun_log import RerunLog

    if isinstance(rrd, str | Path):
        return RerunLog.open(Path(rrd), model), True
    return RerunLog(rrd, model), False
