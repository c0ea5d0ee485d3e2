"""The self-calibration converging: the disparity offset at the image's centre δ and its growth
towards the sides κ it estimates (± their sigmas) and the ones it applies, against the frame, on
the rendered car rig told wrong in two ways (the right principal point +1 px: δ = 1 px, κ = 0;
the right camera turned 0.1° about its vertical axis: δ = κ = f·angle to first order), with what
the told calibration actually has. Writes docs/img/selfcal_convergence.png.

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
        rows.append(
            (
                i,
                e.disparity_offset_px,
                e.disparity_offset_sigma_px,
                e.applied_px,
                e.frames_used,
                e.disparity_curvature_px,
                e.disparity_curvature_sigma_px,
                e.applied_curvature_px,
            )
        )
    return np.array(rows), vo


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--out", default="docs/img/selfcal_convergence.png")
    a = ap.parse_args()
    seq = sv.synth.car(a.frames)
    f = seq.rig.left.fx
    turn = f * math.radians(0.1)
    cases = [
        ("right cx +1 px", told(seq.rig, dx=1.0), (1.0, 0.0)),
        ("right turned +0.1° about y", told(seq.rig, yaw_deg=0.1), (turn, turn)),
    ]
    fig, axes = plt.subplots(1, len(cases), figsize=(11, 4), sharey=False)
    for ax, (label, rig, expected) in zip(axes, cases):
        t, vo = trace(seq, rig)
        seen = t[:, 4] > 0
        for (m, sd, ap_col), name, colour, want in zip(((1, 2, 3), (5, 6, 7)), ("δ", "κ"), ("C0", "C1"), expected):
            ax.fill_between(t[seen, 0], t[seen, m] - t[seen, sd], t[seen, m] + t[seen, sd], color=colour, alpha=0.2)
            ax.plot(t[seen, 0], t[seen, m], color=colour, label=f"{name} estimate ± sigma")
            ax.step(t[:, 0], t[:, ap_col], where="post", color=colour, ls=":", label=f"{name} applied")
            ax.axhline(want, color=colour, ls="--", lw=0.8, label=f"{name} told (first order)")
        ax.set_title(label, fontdict={"fontsize": 10})
        ax.set_xlabel("frame")
        ax.set_ylabel("disparity offset, growth (px)")
        ax.legend(fontsize=8)
        print(f"{label}: {vo.calibration_estimate.summary()}")
    fig.suptitle("Self-calibration on the rendered car rig (f = %.0f px, 0.54 m baseline)" % f, fontsize=11)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
