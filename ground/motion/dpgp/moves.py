"""Elementary changes of a DPGP state's assignments: create a pattern for a trajectory
(eq. 3.9's "new pattern") and move a trajectory between patterns."""

from __future__ import annotations

import numpy as np

from ground.motion.dpgp.options import Settings
from ground.motion.dpgp.state import DPGPState, Pattern


def new_pattern(cfg: Settings, st: DPGPState, i: int, how: str) -> int:
    """Create a pattern for trajectory i with hyperparameters drawn from the eq. 3.9 samples
    weighted by their likelihood (``how="sample"``) or the best one (``"max"``)."""
    ls = st.lnew_s[i]
    if how == "max":
        s = int(np.argmax(ls))
    else:
        w = np.exp(ls - ls.max())
        s = int(st.rng.choice(cfg.sampler.n_mc, p=w / w.sum()))
    lab = st.next_label
    st.next_label += 1
    lh = np.log(st.mc_hyp[s])
    if cfg.kernel.shared_noise and st.log_sn is not None:
        lh[:, 1] = st.log_sn
    st.patterns[lab] = Pattern([], lh)
    return lab


def move(st: DPGPState, i: int, lab: int) -> None:
    """Reassign trajectory i to pattern ``lab`` (−1: none); an emptied pattern is removed."""
    old = st.z[i]
    if old == lab:
        return
    if old >= 0:
        p = st.patterns[old]
        p.members.remove(i)
        p.invalidate()
        if not p.members:
            del st.patterns[old]
    if lab >= 0:
        p = st.patterns[lab]
        p.members.append(i)
        p.invalidate()
    st.z[i] = lab
