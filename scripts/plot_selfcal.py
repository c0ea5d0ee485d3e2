"""The self-calibration converging: the disparity offset it estimates (± its sigma) and the one
it applies, against the frame, on the rendered car rig told wrong in two ways (the right
principal point +1 px, the right camera turned 0.1° about its vertical axis), with the
offset the told calibration actually has (for cx, exactly +1 px; for the turn, f·angle to first
order). Writes docs/img/selfcal_convergence.png.

    python scripts/plot_selfcal.py [--frames 60] [--out docs/img/selfcal_convergence.png]
"""

from __future__ import annotations

import argparse
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import stereovo_rs as sv  # noqa: E402


def told(rig: sv.StereoRig, dx: float = 0.0, yaw_deg: float = 0.0) -> sv.StereoRig:
    r = rig.right
    k = np.array([[r.fx, 0, r.cx + dx], [0, r.fy, r.cy], [0, 0, 1]])
    right = sv.Camera(k, r.width, r.height)
    a = math.radians(yaw_deg)
    q = np.array([[math.cos(a), 0, math.sin(a), 0], [0, 1, 0, 0], [-math.sin(a), 0, math.cos(a), 0], [0, 0, 0, 1]])
    return sv.StereoRig(rig.left, right, q @ rig.T_right_left)


def trace(seq, rig):
    vo = sv.StereoOdometry(rig)
    rows = []
    for i, (l, r) in enumerate(zip(seq.left, seq.right)):
        vo.process(l, r)
        e = vo.calibration_estimate
        rows.append((i, e.disparity_offset_px, e.disparity_offset_sigma_px, e.applied_px, e.frames_used))
    return np.array(rows), vo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--out", default="docs/img/selfcal_convergence.png")
    a = ap.parse_args()
    seq = sv.synth.car(a.frames)
    f = seq.rig.left.fx
    cases = [("right cx +1 px", told(seq.rig, dx=1.0), 1.0), ("right turned +0.1° about y", told(seq.rig, yaw_deg=0.1), f * math.radians(0.1))]
    fig, axes = plt.subplots(1, len(cases), figsize=(11, 4), sharey=False)
    for ax, (label, rig, expected) in zip(axes, cases):
        t, vo = trace(seq, rig)
        seen = t[:, 4] > 0
        ax.fill_between(t[seen, 0], t[seen, 1] - t[seen, 2], t[seen, 1] + t[seen, 2], alpha=0.25, label="estimate ± sigma")
        ax.plot(t[seen, 0], t[seen, 1], label="estimate")
        ax.step(t[:, 0], t[:, 3], where="post", label="applied")
        ax.axhline(expected, color="k", ls="--", lw=0.8, label="told error (first order)")
        ax.set_title(label, fontdict={"fontsize": 10})
        ax.set_xlabel("frame")
        ax.set_ylabel("disparity offset (px)")
        ax.legend(fontsize=8)
        print(f"{label}: {vo.calibration_estimate.summary()}")
    fig.suptitle("Self-calibration on the rendered car rig (f = %.0f px, 0.54 m baseline)" % f, fontsize=11)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
