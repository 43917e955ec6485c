"""The simulated NiMH charger test stand (thesis ch. 4, §4.1.1).

* :mod:`~firmware_sim.charger.pack` -- the pack physics (equivalent circuit, oxygen cycle,
  two-node thermal model, ageing, latent weak-cell defect).
* :mod:`~firmware_sim.charger.stand` -- the stand protocol and sensors: charge → cool →
  discharge → rest until death, yielding :class:`Sample` s.
* :mod:`~firmware_sim.charger.dataset` -- a K-pack data set (``cooling_cycles.csv``, ``packs.csv``).
* :mod:`~firmware_sim.charger.stream` -- one pack's life streamed onto a CAN bus.

Python API used by demos and tests::

    rows, packs = simulate_stand(13, seed=0)          # cooling rows + packs.csv records
    write_stand("out/", rows, packs)
    with open_bus("virtual", "kestrel") as bus:
        summary = stream_pack(bus, pack_seed=101, pack_id=1)
"""

from firmware_sim.charger.dataset import (
    CoolingRows,
    PackRecord,
    pack_seeds,
    simulate_pack,
    simulate_stand,
    write_stand,
)
from firmware_sim.charger.pack import NiMHPack, PackDesign, PackParams
from firmware_sim.charger.stand import (
    CHARGE,
    COOL,
    DEAD,
    DISCHARGE,
    REST,
    Sample,
    StandConfig,
    TestStand,
)
from firmware_sim.charger.stream import SendOptions, StreamHooks, StreamSummary, stream_pack

__all__ = [
    "CHARGE",
    "COOL",
    "DEAD",
    "DISCHARGE",
    "REST",
    "CoolingRows",
    "NiMHPack",
    "PackDesign",
    "PackParams",
    "PackRecord",
    "Sample",
    "SendOptions",
    "StandConfig",
    "StreamHooks",
    "StreamSummary",
    "TestStand",
    "pack_seeds",
    "simulate_pack",
    "simulate_stand",
    "stream_pack",
    "write_stand",
]
