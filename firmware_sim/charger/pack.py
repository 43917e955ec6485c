"""A physics-motivated NiMH pack: equivalent circuit, oxygen cycle, two-node thermal, ageing.

This is the "hardware" the simulated charger test stand cycles (thesis §4.1.1: Roomba NiMH
packs cycled charge → cooling → discharge until they can no longer hold charge). Nothing here
draws the cooling curves of eqs. 4.2/4.3 directly; they emerge from the physics below, and
the thesis's curve families are what an observer fitting the data would see.

Electrical model (per cell, a Thevenin equivalent circuit with two RC pairs)::

    V_cell = OCV(s) + I·R0(T) + v1 + v2            (I > 0 charging)
    dv_k/dt = (I·R_k(T) − v_k) / τ_k,  k = 1, 2   (charge transfer τ1 ~ 30 s,
                                                   diffusion τ2 ~ 10 min)

so at rest (I = 0) the terminal voltage relaxes as a sum of exponentials towards OCV — the
"exponential curve" of eq. 4.2, dominated over a 30-minute rest by the slow diffusion pair.
OCV(s) = E0 + a·s + b·ln(s/(1−s)) (a Nernst-like term), with a steep fall into reversal
below s ≈ 0 so that an exhausted cell in a series string drags the pack to the cut-off.

Oxygen cycle (the overcharge heat of NiMH): near full charge the nickel electrode evolves
oxygen instead of storing charge. A fraction f(s, T) of the current (a logistic in state of
charge whose onset moves earlier at higher temperature) goes to O₂ instead of charge::

    ds/dt = I·(1 − f)/C,     dO/dt = I·f − O/τ_rec

and the O₂ recombines at the hydride electrode with time constant τ_rec, releasing the energy
of the charge that made it as heat (≈ the thermoneutral voltage per coulomb). Gas still in the
cell when the charge stops keeps recombining, so heating continues into the rest.

Thermal model (lumped, two nodes: cell core and pack surface, where the thermistor is)::

    C_c dT_c/dt = Q − (T_c − T_s)/R_cs
    C_s dT_s/dt = (T_c − T_s)/R_cs − (T_s − T_a)/R_sa

Q = Joule heat (I²R0 + v1²/R1 + v2²/R2 per cell) + O₂ recombination heat. Because the core
is hotter than the surface at the end of the charge and recombination heat is still
arriving, the measured surface temperature rises for a few minutes after charging ends and
then decays with the pack's slow time constant — over a 30-minute rest a curve a cubic
(eq. 4.3) describes well.

Every step is integrated exactly for a zero-order-hold input (exponential discretisation of
the RC pairs and the O₂ inventory; the 2×2 thermal system through its eigen-decomposition),
so any step length is stable.

Ageing (applied once per cycle by :meth:`NiMHPack.end_cycle`, driven by what that cycle's
simulation did): hydride-alloy corrosion ``D`` grows with an Arrhenius rate in the cycle's mean
temperature and consumes electrolyte; electrolyte is also lost by venting, in proportion to
the cycle's overcharge (O₂ evolved) and to the charge a cell was driven through in reversal.
While the separator is well filled ageing is slow. Once the fill ``e`` falls below a critical
level the cell dries out, with utilisation u = (e/e_c)^2 of its active material:

* capacity ∝ (1 − D)·u ("can no longer hold charge");
* ohmic and charge-transfer resistance ∝ (1 + g_R·D)/u^p_R, diffusion resistance R2 (and
  with it τ2 = R2·C2) ∝ (1 + g_D·D)/u^p_D: the rest-voltage relaxation of eq. 4.2 grows in
  amplitude and slows down;
* charge acceptance falls: the O₂ onset moves earlier (a more polarised positive electrode
  reaches the oxygen-evolution potential sooner) and recombination slows, so more of each
  charge becomes heat, some of it released after the charge — the temperature curve of
  eq. 4.3 rises and peaks higher.

The positive feedback (less capacity → more overcharge and deeper reversal of that cell →
more venting) makes a cell die quickly once it starts.

Pack-to-pack variation: the twelve cells are grouped as the pack's weakest cell and the other
eleven ("bulk", treated as identical). A latent manufacturing defect (probability ~0.5, e.g. an
under-filled cell) gives the weakest cell a lower initial electrolyte fill. It behaves exactly
like the others until its fill reaches the critical level; then, as the smallest cell of a
series string, it is driven into reversal at the end of each discharge and evolves oxygen early
in each charge, and its heat trips the charger's dT/dt termination before the other cells are
full: short-life packs (< 400 cycles). Packs without the defect dry out uniformly much later
(> 600 cycles). Small continuous variation of capacity, resistance, ageing rates, fill and
thermal coupling gives the spread. Early in life all packs look alike; the differences
appear in the last couple of hundred cycles, as the thesis reports (§4.1).

Numerical note: lives depend slightly on the integration step; a seed reproduces a pack's
life at the same step lengths (:class:`~firmware_sim.charger.stand.StandConfig`).

Death ("can no longer hold charge", §4.1.1) is decided by the test stand from the measured
discharge capacity; see :mod:`firmware_sim.charger.stand`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

ZERO_C_K = 273.15
T_REF_K = 298.15

SOC_REVERSAL = -0.015  # below this an exhausted cell is in reversal (see NiMHPack.step)

# Index of the two cell groups in per-group lists.
BULK = 0
WEAK = 1


@dataclass(frozen=True)
class PackDesign:
    """Nominal design of a pack model and the population it is drawn from.

    All electrical values are per cell at 25 °C; the pack is ``n_cells`` in series.
    Validated at construction (``ValueError`` naming the field).

    ``acceleration`` multiplies every ageing increment: 1.0 is the physical default
    (thesis-like lives of ~270–700 cycles); tests use larger values to age packs in a few
    dozen cycles.
    """

    n_cells: int = 12
    capacity_ah: float = 3.0
    # Equivalent circuit (per cell, 25 °C)
    r0_ohm: float = 0.008
    r1_ohm: float = 0.006
    tau1_s: float = 30.0
    r2_ohm: float = 0.016
    tau2_s: float = 600.0
    resistance_b_k: float = 2000.0  # R(T) = R25·exp(B(1/T − 1/T_ref))
    # Open-circuit voltage OCV(s) = E0 + a·s + b·ln(s/(1−s))
    ocv_e0_v: float = 1.25
    ocv_a_v: float = 0.10
    ocv_b_v: float = 0.025
    # Oxygen cycle
    o2_onset_soc: float = 0.92
    o2_width_soc: float = 0.02
    o2_onset_per_k: float = 0.004  # onset moves this much earlier per K above 25 °C
    tau_recombination_s: float = 150.0
    thermoneutral_v: float = 1.45  # heat released per coulomb recombined (J/C)
    # Two-node thermal model (whole pack)
    c_core_j_k: float = 480.0
    c_surface_j_k: float = 120.0
    r_core_surface_k_w: float = 0.6
    r_surface_ambient_k_w: float = 3.5
    # Ageing
    corrosion_per_cycle: float = 1.2e-4
    corrosion_activation_k: float = 3500.0  # Ea/R of the corrosion (and venting) rate
    electrolyte_per_corrosion: float = 0.6
    venting_per_overcharge: float = 0.0038  # fill lost per (overcharge Ah / capacity Ah)
    venting_per_reversal: float = 0.01  # fill lost per (reversal Ah / capacity Ah)
    critical_fill: float = 0.88
    dryout_exponent: float = 2.0
    resistance_growth: float = 0.5  # R0, R1 multiply by (1 + g·D) / u^p_R
    diffusion_growth: float = 1.0  # R2 (and τ2) multiply by (1 + g·D) / u^p_D
    dryout_resistance_exponent: float = 2.5  # p_R: separator conductivity and active area
    dryout_diffusion_exponent: float = 3.5  # p_D
    recombination_slowdown: float = 2.0  # τ_rec multiplies by (1 + g·D) / u
    onset_shift: float = 0.3  # O₂ onset moves earlier by g·D (corrosion)
    onset_dryout: float = 0.6  # ... and by g·(1 − u) (dry-out: higher polarisation)
    # Population
    defect_probability: float = 0.5
    defect_fill_deficit: tuple[float, float] = (0.085, 0.125)
    fill_sd: float = 0.006
    rate_sd: float = 0.05  # log-normal spread of the ageing rates, per pack
    capacity_sd: float = 0.01
    resistance_sd: float = 0.02
    thermal_sd: float = 0.02
    acceleration: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "defect_fill_deficit":
                lo, hi = v
                if not (0.0 <= lo <= hi < 1.0):
                    raise ValueError(f"PackDesign.{f.name}: need 0 <= lo <= hi < 1, got {v}")
                continue
            if f.name in ("defect_probability",):
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"PackDesign.{f.name}: must be in [0, 1], got {v}")
                continue
            if f.name in ("fill_sd", "rate_sd", "capacity_sd", "resistance_sd", "thermal_sd",
                          "o2_onset_per_k", "onset_shift", "onset_dryout", "resistance_growth",
                          "diffusion_growth", "recombination_slowdown",
                          "dryout_resistance_exponent", "dryout_diffusion_exponent",
                          "electrolyte_per_corrosion", "venting_per_overcharge",
                          "venting_per_reversal",
                          "corrosion_per_cycle", "ocv_a_v", "ocv_b_v"):
                if not (v >= 0.0 and math.isfinite(v)):
                    raise ValueError(f"PackDesign.{f.name}: must be finite and >= 0, got {v}")
                continue
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"PackDesign.{f.name}: must be finite and > 0, got {v}")
        if int(self.n_cells) != self.n_cells or self.n_cells < 2:
            raise ValueError(f"PackDesign.n_cells: need an integer >= 2, got {self.n_cells}")
        if not 0.0 < self.o2_onset_soc < 1.0:
            raise ValueError(f"PackDesign.o2_onset_soc: must be in (0, 1), got "
                             f"{self.o2_onset_soc}")
        if not 0.0 < self.critical_fill < 1.0:
            raise ValueError(f"PackDesign.critical_fill: must be in (0, 1), got "
                             f"{self.critical_fill}")


@dataclass(frozen=True)
class PackParams:
    """One drawn pack: per-group initial values and per-pack rate multipliers.

    Index 0 of each pair is the bulk (``n_cells − 1`` identical cells), index 1 the weakest
    cell. ``defect`` is the latent ground truth (never written to the data sets).
    """

    capacity_ah: tuple[float, float]
    fill: tuple[float, float]
    resistance_scale: tuple[float, float]
    corrosion_scale: float
    venting_scale: float
    thermal_scale: float
    defect: bool

    @classmethod
    def draw(cls, design: PackDesign, rng: np.random.Generator) -> PackParams:
        """Draw a pack from the population of ``design`` using ``rng`` (fixed draw order)."""
        n = design.n_cells
        fills = 1.0 + design.fill_sd * rng.standard_normal(n)
        caps = design.capacity_ah * (1.0 + design.capacity_sd * rng.standard_normal(n))
        res = 1.0 + design.resistance_sd * rng.standard_normal(n)
        defect = bool(rng.random() < design.defect_probability)
        deficit = float(rng.uniform(*design.defect_fill_deficit))
        bad = int(rng.integers(n))
        if defect:
            fills[bad] -= deficit
        weak = int(np.argmin(fills))
        rest = np.ones(n, dtype=bool)
        rest[weak] = False
        rates = np.exp(design.rate_sd * rng.standard_normal(2))
        thermal = float(np.exp(design.thermal_sd * rng.standard_normal()))
        return cls(
            capacity_ah=(float(caps[rest].mean()), float(caps[weak])),
            fill=(float(fills[rest].mean()), float(fills[weak])),
            resistance_scale=(float(res[rest].mean()), float(res[weak])),
            corrosion_scale=float(rates[0]),
            venting_scale=float(rates[1]),
            thermal_scale=thermal,
            defect=defect,
        )


@dataclass
class GroupState:
    """Dynamic and ageing state of one cell group (values per cell)."""

    soc: float
    oxygen_c: float = 0.0
    v1: float = 0.0
    v2: float = 0.0
    corrosion: float = 0.0
    fill: float = 1.0
    # Per-cycle accumulators (reset by end_cycle)
    overcharge_c: float = 0.0
    reversal_c: float = 0.0


@dataclass
class CycleAgeing:
    """What :meth:`NiMHPack.end_cycle` did to the pack (for logs and tests)."""

    capacity_ah: float
    resistance_ohm: float
    overcharge_ah: tuple[float, float]
    reversal_ah: tuple[float, float]
    mean_temp_c: float


def ocv_cell(soc: float, design: PackDesign) -> float:
    """Open-circuit cell voltage OCV(s) = E0 + a·s + b·ln(s/(1−s)), reversal below s≈0."""
    s_lo = 0.002
    if soc >= s_lo:
        s = soc if soc < 0.999 else 0.999
        return design.ocv_e0_v + design.ocv_a_v * s + design.ocv_b_v * math.log(s / (1.0 - s))
    # Exhausted cell driven on by the string: the voltage collapses into reversal
    # (hydrogen evolution on the positive electrode), floor at -0.4 V.
    v_lo = design.ocv_e0_v + design.ocv_a_v * s_lo + design.ocv_b_v * math.log(s_lo / (1 - s_lo))
    return max(v_lo - 100.0 * (s_lo - soc), -0.4)


@dataclass
class NiMHPack:
    """A NiMH pack being cycled. Use :meth:`step` to advance it and read its terminals.

    Parameters
    ----------
    design: the population's nominal design.
    params: this pack's drawn values (:meth:`PackParams.draw`).
    ambient_c: initial temperature (pack starts in equilibrium with the room).
    soc: initial state of charge of every cell.
    """

    design: PackDesign
    params: PackParams
    ambient_c: float = 23.0
    soc: float = 0.5
    groups: list[GroupState] = field(init=False)
    core_c: float = field(init=False)
    surface_c: float = field(init=False)
    voltage_v: float = field(init=False, default=0.0)
    current_a: float = field(init=False, default=0.0)
    _temp_time: float = field(init=False, default=0.0)
    _temp_sum: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        p = self.params
        self.groups = [GroupState(soc=self.soc, fill=p.fill[g]) for g in (BULK, WEAK)]
        self.core_c = self.ambient_c
        self.surface_c = self.ambient_c
        self._mult = (self.design.n_cells - 1, 1)
        self._b_k = self.design.resistance_b_k
        self._thermal_setup()
        self._refresh_electrical()
        self.voltage_v = self._terminal(0.0, 1.0)

    # ----------------------------------------------------------------- set-up
    def _thermal_setup(self) -> None:
        d, k = self.design, self.params.thermal_scale
        cc, cs = d.c_core_j_k, d.c_surface_j_k
        self._rcs = d.r_core_surface_k_w * k
        self._rsa = d.r_surface_ambient_k_w * k
        # x = [T_c, T_s];  dx/dt = A x + b
        a = np.array([[-1.0 / (cc * self._rcs), 1.0 / (cc * self._rcs)],
                      [1.0 / (cs * self._rcs), -(1.0 / self._rcs + 1.0 / self._rsa) / cs]])
        lam, vec = np.linalg.eig(a)
        self._lam = (float(lam[0].real), float(lam[1].real))
        self._vec = vec.real
        self._vinv = np.linalg.inv(vec).real
        # E(dt) = V diag(exp(λ dt)) V⁻¹: store the outer products so E = Σ_k P_k exp(λ_k dt)
        self._proj = [tuple(float(x) for x in np.outer(self._vec[:, i], self._vinv[i, :]).ravel())
                      for i in range(2)]

    def _refresh_electrical(self) -> None:
        """Per-group circuit values from the ageing state (called after each cycle)."""
        d, p = self.design, self.params
        self._cap_c: list[float] = []
        self._r0: list[float] = []
        self._r1: list[float] = []
        self._r2: list[float] = []
        self._tau1: list[float] = []
        self._tau2: list[float] = []
        self._taurec: list[float] = []
        self._onset: list[float] = []
        self._width: list[float] = []
        for g, st in enumerate(self.groups):
            u = self.utilisation(st.fill)
            dmg = st.corrosion
            scale = p.resistance_scale[g]
            self._cap_c.append(3600.0 * p.capacity_ah[g] * max(1.0 - dmg, 0.0) * u)
            ohmic = scale * (1.0 + d.resistance_growth * dmg) / u ** d.dryout_resistance_exponent
            diff = scale * (1.0 + d.diffusion_growth * dmg) / u ** d.dryout_diffusion_exponent
            self._r0.append(d.r0_ohm * ohmic)
            self._r1.append(d.r1_ohm * ohmic)
            self._r2.append(d.r2_ohm * diff)
            self._tau1.append(d.tau1_s * ohmic / scale)
            # τ2 = R2·C2 with the diffusion capacitance C2 unchanged: grows with R2.
            self._tau2.append(d.tau2_s * diff / scale)
            self._taurec.append(d.tau_recombination_s * (1.0 + d.recombination_slowdown * dmg) / u)
            # A drier, more polarised cell reaches the O₂-evolution potential earlier in its
            # charge, and over a wider range of state of charge.
            self._onset.append(d.o2_onset_soc - d.onset_shift * dmg - d.onset_dryout * (1 - u))
            self._width.append(d.o2_width_soc / u)
        self._gc = [
            (self._mult[g], self._cap_c[g], self._onset[g], self._width[g], self._taurec[g],
             self._r0[g], self._r1[g], self._r2[g], self._tau1[g], self._tau2[g])
            for g in (BULK, WEAK)
        ]

    def utilisation(self, fill: float) -> float:
        """Usable fraction of the active material at electrolyte fill ``fill`` (dry-out)."""
        d = self.design
        if fill >= d.critical_fill:
            return 1.0
        return max(fill / d.critical_fill, 0.05) ** d.dryout_exponent

    # ----------------------------------------------------------------- physics
    def _terminal(self, current_a: float, f_t: float) -> float:
        v = 0.0
        for g, st in enumerate(self.groups):
            v += self._mult[g] * (ocv_cell(st.soc, self.design) + current_a * self._r0[g] * f_t
                                  + st.v1 + st.v2)
        return v

    def step(self, current_a: float, dt_s: float, ambient_c: float) -> None:
        """Advance the pack by ``dt_s`` seconds at constant ``current_a`` (> 0 charges).

        Updates :attr:`voltage_v` (terminal voltage at the end of the step, with the
        resistances at the step's starting temperature), :attr:`core_c`, :attr:`surface_c`.
        Exact for a zero-order-hold current over the step (the heat power is the step's mean).
        """
        if dt_s <= 0.0:
            return
        exp = math.exp
        d = self.design
        core = self.core_c
        # R(T) = R25 exp(B (1/T - 1/T_ref)): resistances fall as the pack warms
        f_t = exp(self._b_k * (1.0 / (core + ZERO_C_K) - 1.0 / T_REF_K))
        i = current_a
        energy = 0.0
        volt = 0.0
        hot_shift = d.o2_onset_per_k * (core - 25.0)
        for st, (m, cap, onset, width, taurec, r0, r1, r2, tau1, tau2) in zip(
                self.groups, self._gc, strict=True):
            soc = st.soc
            # O₂ fraction of the charging current: logistic in s, onset earlier when hot
            if i > 0.0:
                x = (soc - onset + hot_shift) / width
                f = 1.0 / (1.0 + exp(-x)) if x > -50.0 else 0.0
            else:
                f = 0.0
            gen = i * f  # A of O₂ evolution
            # ds/dt = I (1 - f) / C
            soc += i * (1.0 - f) * dt_s / cap
            if soc > 1.0:  # nothing left to store: the excess also goes to O₂
                gen += (soc - 1.0) * cap / dt_s
                soc = 1.0
            elif soc < SOC_REVERSAL and i < 0.0:
                # Exhausted and driven on by the rest of the string: the cell is in reversal,
                # the current electrolyses water (H₂ on the positive) instead of discharging;
                # the electrical energy the string forces through it (|I|·|V|) becomes heat.
                rev = (SOC_REVERSAL - soc) * cap
                soc = SOC_REVERSAL
                st.reversal_c += rev
                energy -= m * rev * ocv_cell(SOC_REVERSAL, d)
            st.soc = soc
            # dO/dt = gen - O/τ_rec  (exact for constant gen over the step)
            a = exp(-dt_s / taurec)
            o_old = st.oxygen_c
            o_new = o_old * a + gen * taurec * (1.0 - a)
            recombined = o_old + gen * dt_s - o_new
            st.oxygen_c = o_new
            st.overcharge_c += gen * dt_s
            # dv_k/dt = (I R_k - v_k)/τ_k  (τ_k = R_k C_k, so it scales with R(T) too)
            r1t = r1 * f_t
            r2t = r2 * f_t
            a1 = exp(-dt_s / (tau1 * f_t))
            a2 = exp(-dt_s / (tau2 * f_t))
            v1_old, v2_old = st.v1, st.v2
            v1 = v1_old * a1 + i * r1t * (1.0 - a1)
            v2 = v2_old * a2 + i * r2t * (1.0 - a2)
            st.v1, st.v2 = v1, v2
            # Joule heat (mean of the step's end points for the RC pairs) + recombination heat
            v1m = 0.5 * (v1_old + v1)
            v2m = 0.5 * (v2_old + v2)
            r0t = r0 * f_t
            joule = (i * i * r0t + v1m * v1m / r1t + v2m * v2m / r2t) * dt_s
            energy += m * (joule + recombined * d.thermoneutral_v)
            # V_cell = OCV(s) + I R0 + v1 + v2
            volt += m * (ocv_cell(soc, d) + i * r0t + v1 + v2)
        q = energy / dt_s  # W, held constant over the step
        # Steady state for this Q: T_s* = T_a + Q R_sa, T_c* = T_s* + Q R_cs
        ts_inf = ambient_c + q * self._rsa
        tc_inf = ts_inf + q * self._rcs
        e0 = exp(self._lam[0] * dt_s)
        e1 = exp(self._lam[1] * dt_s)
        p0, p1 = self._proj
        dc = core - tc_inf
        ds = self.surface_c - ts_inf
        # x(dt) = x* + V diag(exp(λ dt)) V⁻¹ (x(0) − x*)
        self.core_c = tc_inf + (p0[0] * e0 + p1[0] * e1) * dc + (p0[1] * e0 + p1[1] * e1) * ds
        self.surface_c = ts_inf + (p0[2] * e0 + p1[2] * e1) * dc + (p0[3] * e0 + p1[3] * e1) * ds
        self._temp_time += dt_s
        self._temp_sum += 0.5 * (core + self.core_c) * dt_s
        self.current_a = i
        self.voltage_v = volt

    # ----------------------------------------------------------------- ageing
    def end_cycle(self) -> CycleAgeing:
        """Apply one cycle's ageing from what the cycle did; reset the cycle accumulators.

        Per group, with A(T) = exp(−Ea/R (1/T̄ − 1/T_ref)) at the cycle's mean core
        temperature T̄, q = overcharge (O₂ evolved) and r = charge driven through the cell in
        reversal, both in units of the nominal capacity, and κ the pack's rate multipliers::

            ΔD = k_D A(T) κ_D · acceleration                                  (corrosion)
            Δe = −(c_e ΔD + (k_v q + k_r r) A(T) κ_v · acceleration)   (electrolyte loss)
        """
        d, p = self.design, self.params
        t_mean = self._temp_sum / self._temp_time if self._temp_time > 0 else self.core_c
        arr = math.exp(-d.corrosion_activation_k * (1.0 / (t_mean + ZERO_C_K) - 1.0 / T_REF_K))
        oc_ah: list[float] = []
        rev_ah: list[float] = []
        for st in self.groups:
            q = st.overcharge_c / (3600.0 * d.capacity_ah)
            r = st.reversal_c / (3600.0 * d.capacity_ah)
            oc_ah.append(st.overcharge_c / 3600.0)
            rev_ah.append(st.reversal_c / 3600.0)
            dd = d.corrosion_per_cycle * arr * p.corrosion_scale * d.acceleration
            st.corrosion += dd
            vent = (d.venting_per_overcharge * q + d.venting_per_reversal * r) * arr
            st.fill -= d.electrolyte_per_corrosion * dd + vent * p.venting_scale * d.acceleration
            st.overcharge_c = 0.0
            st.reversal_c = 0.0
        self._temp_time = 0.0
        self._temp_sum = 0.0
        self._refresh_electrical()
        return CycleAgeing(self.capacity_ah, self.resistance_ohm, (oc_ah[0], oc_ah[1]),
                           (rev_ah[0], rev_ah[1]), t_mean)

    # ----------------------------------------------------------------- readouts
    @property
    def capacity_ah(self) -> float:
        """Capacity of the series string = its smallest cell group's (Ah)."""
        return min(self._cap_c) / 3600.0

    @property
    def resistance_ohm(self) -> float:
        """Total DC resistance of the pack at 25 °C (R0 + R1 + R2 summed over cells)."""
        return sum(self._mult[g] * (self._r0[g] + self._r1[g] + self._r2[g]) for g in (0, 1))

    @property
    def max_soc(self) -> float:
        """State of charge of the fullest cell group."""
        return max(self.groups[0].soc, self.groups[1].soc)

    @property
    def min_soc(self) -> float:
        """State of charge of the emptiest cell group."""
        return min(self.groups[0].soc, self.groups[1].soc)
