"""Online clustering study (thesis §3.2.3 online use, Figs. 3-4 and 3-15; §3.3.3 rates).

Trajectories are added to a DPGP one at a time (``add_trajectory``: the new trajectory goes to
its most likely pattern, possibly a new one, eqs. 3.8–3.9, with periodic full Gibbs sweeps as
the model is configured); after each addition the number of patterns is recorded. With true
labels, the final clustering is compared pairwise (§3.3.3):

- ``same_pattern_split`` = P(different clusters | same true pattern)
  (thesis BLOCKS: 0.2625),
- ``different_patterns_merged`` = P(same cluster | different true patterns)
  (thesis BLOCKS: 0.1567),

both over all unordered pairs i < j of trajectories.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from kestrel.cli import InputError
from kestrel.tracks.trajectory import Trajectory


def co_clustering_errors(assignments: Sequence, labels: Sequence) -> dict[str, float]:
    """The two pairwise error rates of the module docstring (NaN when a case has no pair)."""
    a = np.asarray(assignments)
    lab = np.asarray(labels)
    if len(a) != len(lab):
        raise ValueError("assignments and labels differ in length")
    iu = np.triu_indices(len(a), k=1)
    same_true = (lab[:, None] == lab[None, :])[iu]
    same_pred = (a[:, None] == a[None, :])[iu]
    n_same, n_diff = int(same_true.sum()), int((~same_true).sum())
    return {
        "same_pattern_split": float((same_true & ~same_pred).sum() / n_same) if n_same
        else float("nan"),
        "different_patterns_merged": float((~same_true & same_pred).sum() / n_diff) if n_diff
        else float("nan"),
        "n_pairs_same": n_same,
        "n_pairs_different": n_diff,
    }


def run_clusters(
    tracks: Sequence[Trajectory],
    labels: dict[str, str] | None = None,
    seed: int | None = 0,
    model_factory: Callable[[int | None], object] | None = None,
    quiet: bool = True,
) -> dict:
    """Add ``tracks`` one at a time to a fresh DPGP; the JSON document of ``ground clusters``.

    ``model_factory(seed)`` makes the model (default ``DPGP(random_state=seed)``); it must
    offer ``add_trajectory``, ``n_patterns_`` and ``assignments_`` (one pattern index per
    trajectory added, in order).
    """
    from kestrel.progress import progress

    if model_factory is None:
        from ground.motion.dpgp import DPGP

        def model_factory(s: int | None) -> object:
            return DPGP(random_state=s)

    if labels is not None:
        missing = [t.track_id for t in tracks if t.track_id not in labels]
        if missing:
            raise InputError(f"labels lack {len(missing)} track(s), e.g. {missing[0]!r}")
    model = model_factory(seed)
    counts = []
    for i, tr in enumerate(progress(tracks, total=len(tracks), desc="clusters", quiet=quiet)):
        model.add_trajectory(tr)
        counts.append({"n_trajectories": i + 1, "n_patterns": int(model.n_patterns_)})
    doc: dict = {"counts": counts, "seed": seed, "n_trajectories": len(tracks),
                 "final_n_patterns": counts[-1]["n_patterns"] if counts else 0}
    assign = [int(a) for a in np.asarray(model.assignments_).reshape(-1)]
    doc["assignments"] = dict(zip([t.track_id for t in tracks], assign, strict=True))
    if labels is not None:
        true = [labels[t.track_id] for t in tracks]
        doc["n_true_patterns"] = len(set(true))
        doc["co_clustering"] = co_clustering_errors(assign, true)
        doc["thesis_blocks"] = {"same_pattern_split": 0.2625,
                                "different_patterns_merged": 0.1567}
    return doc


def plot_counts(doc: dict, out_dir: str) -> str:
    """Number of patterns vs number of trajectories (cf. Fig. 3-15); returns the PNG path."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    n = [c["n_trajectories"] for c in doc["counts"]]
    k = [c["n_patterns"] for c in doc["counts"]]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.step(n, k, where="post", label="DPGP")
    if "n_true_patterns" in doc:
        ax.axhline(doc["n_true_patterns"], color="k", ls="--", label="true patterns")
    ax.set_xlabel("trajectories added")
    ax.set_ylabel("motion patterns")
    ax.grid(alpha=0.3)
    ax.legend()
    p = os.path.join(out_dir, "patterns_vs_trajectories.png")
    fig.tight_layout()
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p
