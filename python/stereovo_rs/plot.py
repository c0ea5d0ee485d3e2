"""Pictures of a run: the path from above, the position error against the distance
travelled (and split into lateral, vertical and along-track parts, where the drift of a
straight drive shows), the per-frame rotation error and the inlier count. Needs matplotlib
(``pip install stereovo-rs[plot]``); :func:`trajectory_errors` computes the curves without it.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Dict, Optional, Union

import numpy as np

from ._stereovo_rs import evaluate, load_trajectory

_PathLike = Union[str, Path]


def trajectory_errors(gt: np.ndarray, est: np.ndarray) -> Dict[str, np.ndarray]:
    """Errors of (N, 4, 4) estimated poses against (N, 4, 4) ground truth, both T_0_i.

    Returns ``distance`` (ground-truth path length up to each frame), ``position`` (|t_est -
    t_gt|), ``lateral``, ``vertical`` and ``along`` (that error in the ground-truth camera's
    own axes at each frame: x right, y down, z forward, so a straight drive's sideways drift is
    ``lateral``), and ``rotation_deg`` (per-frame relative rotation error, entry 0 for frame 1).
    """
    n = min(len(gt), len(est))
    g, e = np.asarray(gt[:n], float), np.asarray(est[:n], float)
    steps = np.linalg.norm(np.diff(g[:, :3, 3], axis=0), axis=1)
    distance = np.concatenate([[0.0], np.cumsum(steps)])
    diff = e[:, :3, 3] - g[:, :3, 3]
    # In the ground-truth camera's axes: R_gt^T (t_est - t_gt).
    local = np.einsum("nji,nj->ni", g[:, :3, :3], diff)
    rot = []
    for i in range(1, n):
        d = np.linalg.inv(np.linalg.inv(g[i - 1]) @ g[i]) @ (np.linalg.inv(e[i - 1]) @ e[i])
        r = d[:3, :3]
        # atan2 of sine and cosine: acos((tr - 1) / 2) loses half the digits near 0.
        sin = 0.5 * np.linalg.norm([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        rot.append(np.degrees(np.arctan2(sin, (np.trace(r) - 1) / 2)))
    return {
        "distance": distance,
        "position": np.linalg.norm(diff, axis=1),
        "lateral": local[:, 0],
        "vertical": local[:, 1],
        "along": local[:, 2],
        "rotation_deg": np.array(rot),
    }


def plot_run(
    est: _PathLike,
    out: _PathLike,
    gt: Optional[_PathLike] = None,
    log: Optional[_PathLike] = None,
    title: Optional[str] = None,
    units: str = "trajectory units",
) -> Path:
    """Draws the path from above (x right, z forward); with `gt`, the position error against
    the distance travelled, its lateral / vertical / along-track parts and the per-frame
    rotation error; with a `stereovo run --log` CSV, the inliers per frame. `units` labels the
    axes (the calibration's: "m" for KITTI, "cm" for the paper's rig). Writes `out` (PNG, SVG,
    PDF)."""
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"{out} is a folder: give the image's file name (e.g. {out / 'trajectory.png'})")
    if out.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise ValueError(f"{out}: give a file name ending in .png, .svg or .pdf (the format follows it)")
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
    panels = 1 + (3 if g is not None else 0) + bool(rows)
    cols = min(panels, 2 if panels > 2 else panels)
    nrows = (panels + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(6 * cols, 4.6 * nrows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[panels:]:
        ax.set_visible(False)
    ax = flat.pop(0)
    ax.plot(e[:, 0, 3], e[:, 2, 3], "-", color="tab:blue", label="stereovo")
    if g is not None:
        ax.plot(g[:, 0, 3], g[:, 2, 3], "--", color="k", label="ground truth")
    # User strings (units, title, names) are plain text, never mathtext.
    ax.set_xlabel(f"x, right ({units})", parse_math=False)
    ax.set_ylabel(f"z, forward ({units})", parse_math=False)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("path seen from above")
    ax.legend(loc="upper left")
    # A nearly straight path hides its drift at equal scale: add the same view with x stretched.
    xs = np.concatenate([e[:, 0, 3]] + ([g[:, 0, 3]] if g is not None else []))
    zs = np.concatenate([e[:, 2, 3]] + ([g[:, 2, 3]] if g is not None else []))
    if np.ptp(zs) > 0 and np.ptp(xs) < 0.1 * np.ptp(zs):
        inset = ax.inset_axes((0.62, 0.08, 0.34, 0.55))
        inset.plot(e[:, 0, 3], e[:, 2, 3], "-", color="tab:blue")
        if g is not None:
            inset.plot(g[:, 0, 3], g[:, 2, 3], "--", color="k")
        inset.set_title("x stretched", fontsize=8)
        inset.tick_params(labelsize=7)
    if g is not None:
        n = min(len(g), len(e))
        ev = evaluate(g[:n], e[:n])
        err = trajectory_errors(g[:n], e[:n])
        dist = err["distance"]
        ax = flat.pop(0)
        ax.plot(dist, err["position"], color="tab:blue")
        ax.set_xlabel(f"distance travelled ({units})", parse_math=False)
        ax.set_ylabel(f"position error ({units})", parse_math=False)
        ax.set_title(f"position error; final drift {ev.final_drift_percent:.2f} % of the distance")
        ax.grid(alpha=0.3)
        # The drift of a straight drive is a few per mille of the path: too small to see in the
        # top view, clear in the error's parts in the camera's own axes.
        ax = flat.pop(0)
        ax.plot(dist, err["lateral"], color="tab:orange", label="lateral (x, right)")
        ax.plot(dist, err["vertical"], color="tab:green", label="vertical (y, down)")
        ax.plot(dist, err["along"], color="tab:purple", label="along track (z, forward)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_xlabel(f"distance travelled ({units})", parse_math=False)
        ax.set_ylabel(f"error ({units})", parse_math=False)
        ax.set_title("position error in the true camera's axes")
        ax.legend()
        ax.grid(alpha=0.3)
        ax = flat.pop(0)
        ax.plot(range(1, n), err["rotation_deg"], color="tab:red")
        ax.set_xlabel("frame")
        ax.set_ylabel("rotation error per frame (deg)")
        ax.set_title(f"per-frame rotation error; mean {ev.mean_rpe_rotation_deg:.3f}°")
        ax.grid(alpha=0.3)
    if rows:
        ax = flat.pop(0)
        ax.bar([int(r["frame"]) for r in rows], [int(r["inliers"]) for r in rows], color="tab:purple")
        ax.set_xlabel("frame")
        ax.set_ylabel("inliers")
        ax.set_title("inliers per frame")
    if title:
        fig.suptitle(title, parse_math=False)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
