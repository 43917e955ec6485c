"""The onboard battery monitor: CAN frames in, health frames and replacement alerts out.

* :mod:`onboard.monitor.intake` -- one iterator of ``can.Message`` from a bus or a log;
* :mod:`onboard.monitor.segmenter` -- sample pairing and cooling-rest segmentation;
* :mod:`onboard.monitor.monitor` -- :class:`Monitor`, the runtime for every pack of a rack
  (thesis §4.1.2, eq. 4.10);
* :mod:`onboard.monitor.pack` -- what it keeps per pack, its settings and hooks;
* :mod:`onboard.monitor.journal` -- the append-only journal (cycle records, checkpoints);
* :mod:`onboard.monitor.state` -- crash-consistent per-pack state: validation and replay;
* :mod:`onboard.monitor.outputs` -- the monitor's DBC frames;
* :mod:`onboard.monitor.rerun_log` -- rerun logging and its blueprint;
* :mod:`onboard.monitor.cli` -- ``onboard monitor``.

In-process use (e.g. a demo)::

    with open_bus("virtual", "kestrel") as bus, Monitor(model, bus, rrd="m.rrd") as mon:
        summary = mon.run_batches(bus_batches(bus, idle_timeout=2.0), exit_on_dead=True)
"""

from onboard.monitor.intake import bus_batches, bus_messages, log_messages
from onboard.monitor.monitor import AlertEvent, Monitor, MonitorHooks, MonitorSettings
from onboard.monitor.outputs import HealthReport

__all__ = [
    "AlertEvent", "HealthReport", "Monitor", "MonitorHooks", "MonitorSettings", "bus_batches",
    "bus_messages", "log_messages",
]
