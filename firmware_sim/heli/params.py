"""The few ArduCopter parameters the simulated helicopter honours (names, units, ranges as in
ArduCopter so ground stations show familiar values).

========================  =========  ========================================================
name                      units      effect here
========================  =========  ========================================================
SYSID_THISMAV             —          vehicle system id (stored; applied on restart, as ArduPilot)
WPNAV_SPEED               cm/s       horizontal speed limit in GUIDED / RTL
WPNAV_SPEED_UP            cm/s       climb rate
WPNAV_SPEED_DN            cm/s       descent rate (except landing)
LAND_SPEED                cm/s       final descent rate (LAND, end of RTL)
RTL_ALT                   cm         RTL return altitude (minimum)
FS_GCS_ENABLE             —          0 off, otherwise GCS-heartbeat failsafe: hover, then RTL
FS_GCS_TIMEOUT            s          heartbeat silence that triggers the failsafe
========================  =========  ========================================================
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    lo: float
    hi: float
    integer: bool = False


def default_params(speed_cms: float, sysid: int = 1) -> list[ParamSpec]:
    """Parameter table; ``speed_cms`` is the scenario's default WPNAV_SPEED."""
    return [
        ParamSpec("SYSID_THISMAV", float(sysid), 1, 255, True),
        ParamSpec("WPNAV_SPEED", float(speed_cms), 20, 20000),
        ParamSpec("WPNAV_SPEED_UP", 250.0, 10, 1000),
        ParamSpec("WPNAV_SPEED_DN", 150.0, 10, 500),
        ParamSpec("LAND_SPEED", 50.0, 30, 200),
        ParamSpec("RTL_ALT", 3000.0, 200, 30000),
        ParamSpec("FS_GCS_ENABLE", 1.0, 0, 7, True),
        ParamSpec("FS_GCS_TIMEOUT", 5.0, 2, 120),
    ]


class ParamStore:
    """Ordered parameter values with range checks."""

    def __init__(self, specs: list[ParamSpec]) -> None:
        self.specs = {s.name: s for s in specs}
        self.names = [s.name for s in specs]
        self.values = {s.name: s.default for s in specs}

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def set(self, name: str, value: float) -> bool:
        """Set if known and within range; returns whether it was accepted."""
        s = self.specs.get(name)
        if s is None or value != value or not (s.lo <= value <= s.hi):
            return False
        self.values[name] = float(round(value)) if s.integer else float(value)
        return True
