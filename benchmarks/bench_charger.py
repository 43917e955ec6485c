"""Charger simulator throughput: stand cycles/s and CAN streaming frames/s (virtual bus).

Baselines measured in the same run: (a) the pack physics alone (no sampling, no frames);
(b) FrameCodec.encode + bus.send of the same number of frames with fixed signal values.
"""
import time
import uuid

from firmware_sim.charger.stand import TestStand
from firmware_sim.charger.stream import stream_pack
from kestrel.can import FrameCodec, open_bus


def main() -> None:
    seed = 5
    t0 = time.perf_counter()
    st = TestStand(seed, record_all=False)
    for _ in st.samples():
        pass
    phys = time.perf_counter() - t0
    cycles = st.death_cycle
    print(f"stand physics only: {cycles} cycles in {phys:.2f} s = {cycles / phys:.0f} cycles/s")
    chan = f"bench-{uuid.uuid4().hex[:6]}"
    with open_bus("virtual", chan) as tx:
        s = stream_pack(tx, seed)
    print(f"stream_pack: {s.frames_sent} frames, {s.cycles} cycles in {s.wall_s:.2f} s = "
          f"{s.frames_per_s:.0f} frames/s ({s.cycles / s.wall_s:.0f} cycles/s)")
    codec = FrameCodec()
    with open_bus("virtual", chan) as tx:
        t0 = time.perf_counter()
        for k in range(s.frames_sent // 2):
            tx.send(codec.encode("PackTiming", {"PackId": 1, "Cycle": 5, "PhaseTime": 12.5},
                                 timestamp=float(k), counter=k % 16))
            tx.send(codec.encode("PackTelemetry", {"PackId": 1, "Phase": 2, "Voltage": 16.7,
                                                   "Temperature": 30.0, "Current": 0.0},
                                 timestamp=float(k), counter=k % 16))
        base = time.perf_counter() - t0
    n = 2 * (s.frames_sent // 2)
    print(f"baseline encode+send only: {n} frames in {base:.2f} s = {n / base:.0f} frames/s; "
          f"stream_pack runs at {s.frames_per_s / (n / base):.2f}x the baseline")


if __name__ == "__main__":
    main()
