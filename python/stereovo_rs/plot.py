"""Pictures of a run: the estimated (and ground-truth) path from above, per-frame error and
inlier count. Needs matplotlib (``pip install stereovo-rs[plot]``)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Optional, Union

import numpy as np

from ._stereovo_rs import evaluate, load_trajectory

_PathLike = Union[str, Path]


def plot_run(
    est: _PathLike,
    out: _PathLike,
    gt: Optional[_PathLike] = None,
    log: Optional[_PathLike] = None,
    title: Optional[str] = None,
) -> Path:
    """Draws the path from above (x right, z forward), the per-frame relative errors against
    `gt` and the inlier count from a `stereovo run --log` CSV; writes `out` (PNG, SVG, PDF)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the optional extra
        raise ImportError("plotting needs matplotlib: pip install 'stereovo-rs[plot]'") from err
    e = load_trajectory(str(est))
    g = load_trajectory(str(gt)) if gt is not None else None
    rows = []
    if log is not None:
        with open(log, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("inliers")]
    panels = 1 + (g is not None) + bool(rows)
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, 5), squeeze=False)
    ax = axes[0][0]
    ax.plot(e[:, 0, 3], e[:, 2, 3], "-", color="tab:blue", label="stereovo")
    if g is not None:
        ax.plot(g[:, 0, 3], g[:, 2, 3], "--", color="k", label="ground truth")
    ax.set_xlabel("x (right)")
    ax.set_ylabel("z (forward)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("path seen from above")
    ax.legend()
    k = 1
    if g is not None:
        n = min(len(g), len(e))
        ev = evaluate(g[:n], e[:n])
        ax = axes[0][k]
        k += 1
        rot, trans = [], []
        for i in range(1, n):
            dg = np.linalg.inv(g[i - 1]) @ g[i]
            de = np.linalg.inv(e[i - 1]) @ e[i]
            d = np.linalg.inv(dg) @ de
            # atan2 of sine and cosine: acos((tr - 1) / 2) loses half the digits near 0.
            r = d[:3, :3]
            sin = 0.5 * np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
            rot.append(np.degrees(np.arctan2(sin, (np.trace(r) - 1) / 2)))
            trans.append(np.linalg.norm(d[:3, 3]))
        ax.plot(range(1, n), rot, color="tab:red", label="rotation (deg)")
        ax2 = ax.twinx()
        ax2.plot(range(1, n), trans, color="tab:green", label="translation")
        ax.set_xlabel("frame")
        ax.set_ylabel("rotation error (deg)", color="tab:red")
        ax2.set_ylabel("translation error", color="tab:green")
        ax.set_title(f"per-frame error; drift {ev.final_drift_percent:.2f} %")
    if rows:
        ax = axes[0][k]
        ax.bar([int(r["frame"]) for r in rows], [int(r["inliers"]) for r in rows], color="tab:purple")
        ax.set_xlabel("frame")
        ax.set_ylabel("inliers")
        ax.set_title("inliers per frame")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
