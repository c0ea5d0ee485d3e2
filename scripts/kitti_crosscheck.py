#!/usr/bin/env python3
"""Second opinion on the KITTI subset: runs stereovo and an independent OpenCV stereo VO
(Shi-Tomasi corners, pyramidal LK with a forward-backward check, SGBM depth, solvePnPRansac +
Levenberg-Marquardt; nothing shared with stereovo but the images and calib.txt) and prints, per
segment, each one's per-frame error against the ground truth and their disagreement with each
other. Where two unrelated estimators agree with each other far better than either agrees with
the ground truth, the difference is in the ground truth (or in the calibration both read), not
in the estimator. A second, estimator-free check follows: distant corners (disparity 1-12 px)
are followed by chained pyramidal LK from frame a to frame b, and each trajectory's motion
a -> b (with SGBM depth) predicts where they land: the median miss in pixels says which
trajectory the images support. With three measurements of each frame's motion (stereovo,
OpenCV, ground truth), the three-cornered hat turns their pairwise RMS differences into each
one's own error.

    python scripts/kitti_crosscheck.py [KITTI_DIR] [--split 12]

Needs numpy, opencv-python(-headless) and the stereovo_rs package.
"""

import argparse
import os
from pathlib import Path

import cv2
import numpy as np

import stereovo_rs as svo


def read_gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise SystemExit(f"cannot read {path}")
    return img


def rotvec_deg(R: np.ndarray) -> np.ndarray:
    return np.degrees(cv2.Rodrigues(R)[0].ravel())


def angle_deg(R: np.ndarray) -> float:
    return float(np.linalg.norm(rotvec_deg(R)))


def make_sgbm():
    return cv2.StereoSGBM_create(  # type: ignore[attr-defined]
        0, 128, 5, P1=8 * 25, P2=32 * 25, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_HH,
    )


def track_fb(prev: np.ndarray, cur: np.ndarray, pts: np.ndarray, tol: float):
    """Pyramidal LK prev -> cur with a forward-backward check: (new positions, ok mask)."""
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts, None, winSize=(21, 21), maxLevel=3)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, nxt, None, winSize=(21, 21), maxLevel=3)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(back - pts, axis=1) < tol)
    return nxt, ok


def opencv_steps(left, right, P0: np.ndarray, baseline: float) -> list[np.ndarray]:
    """Relative poses T_(i-1)_i of the OpenCV pipeline."""
    K = P0[:, :3]
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    sgbm = make_sgbm()
    steps = []
    prev = None
    for l, r in zip(left, right):
        disp = sgbm.compute(l, r).astype(np.float32) / 16.0
        if prev is not None:
            pl, pdisp = prev
            pts = cv2.goodFeaturesToTrack(pl, 3000, 0.01, 7).reshape(-1, 2).astype(np.float32)
            nxt, ok = track_fb(pl, l, pts, 0.5)
            ix = np.round(pts).astype(int)
            d = pdisp[ix[:, 1], ix[:, 0]]
            ok &= d > 2
            p, q, d = pts[ok], nxt[ok], d[ok]
            Z = f * baseline / d
            X = np.c_[(p[:, 0] - cx) * Z / f, (p[:, 1] - cy) * Z / f, Z]
            _, rv, tv, inl = cv2.solvePnPRansac(
                X, q, K, None, reprojectionError=1.0, iterationsCount=500, flags=cv2.SOLVEPNP_ITERATIVE
            )
            inl = inl.ravel()
            rv, tv = cv2.solvePnPRefineLM(X[inl], q[inl], K, None, rv, tv)
            M = np.eye(4)
            M[:3, :3] = cv2.Rodrigues(rv)[0]
            M[:3, 3] = tv.ravel()
            steps.append(np.linalg.inv(M))  # motion (prev -> cur points) to pose of cur in prev
        prev = (l, disp)
    return steps


def far_point_miss(left, right, P0: np.ndarray, baseline: float, a: int, b: int, trajectories):
    """Median (du, dv) in px between where distant corners of frame a are seen in frame b and
    where each trajectory's motion a -> b puts them; also the number of corners."""
    K = P0[:, :3]
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    disp = make_sgbm().compute(left[a], right[a]).astype(np.float32) / 16.0
    pts = cv2.goodFeaturesToTrack(left[a], 4000, 0.005, 5).reshape(-1, 2).astype(np.float32)
    cur, ok = pts.copy(), np.ones(len(pts), bool)
    for i in range(a + 1, b + 1):
        cur, step_ok = track_fb(left[i - 1], left[i], cur, 0.3)
        ok &= step_ok
    ix = np.round(pts).astype(int)
    d = disp[ix[:, 1], ix[:, 0]]
    sel = ok & (d > 1) & (d < 12)
    p, q, d = pts[sel], cur[sel], d[sel]
    Z = f * baseline / d
    X = np.c_[(p[:, 0] - cx) * Z / f, (p[:, 1] - cy) * Z / f, Z, np.ones(len(Z))]
    out = []
    for traj in trajectories:
        Y = (np.linalg.inv(traj[b]) @ traj[a] @ X.T).T
        u, v = f * Y[:, 0] / Y[:, 2] + cx, f * Y[:, 1] / Y[:, 2] + cy
        out.append((float(np.median(q[:, 0] - u)), float(np.median(q[:, 1] - v))))
    return out, int(sel.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = os.environ.get("STEREOVO_KITTI_DIR", str(Path(__file__).parent.parent / "../shared/data/kitti_odometry/KITTI_sequence_1"))
    ap.add_argument("kitti_dir", nargs="?", default=default)
    ap.add_argument("--split", type=int, default=12, help="first frame of the second segment")
    a = ap.parse_args()
    k = Path(a.kitti_dir)
    names = sorted(p.name for p in (k / "image_l").glob("*.png"))
    left = [read_gray(k / "image_l" / n) for n in names]
    right = [read_gray(k / "image_r" / n) for n in names]
    h, w = left[0].shape
    rig = svo.StereoRig.from_file(str(k / "calib.txt"), image_size=(w, h))
    P0 = np.loadtxt(k / "calib.txt")[0].reshape(3, 4)
    gt = svo.load_trajectory(str(k / "poses.txt"))

    vo = svo.StereoOdometry(rig)
    for l, r in zip(left, right):
        vo.process(l, r)
    traj = vo.trajectory
    ours = [np.linalg.inv(traj[i - 1]) @ traj[i] for i in range(1, len(traj))]
    cv = opencv_steps(left, right, P0, rig.baseline)
    truth = [np.linalg.inv(gt[i - 1]) @ gt[i] for i in range(1, len(gt))]

    def rot_err(a, b):
        return np.array([angle_deg(x[:3, :3].T @ y[:3, :3]) for x, y in zip(a, b)])

    def trans_err_mm(a, b):
        return np.array([1000 * (x[:3, 3] - y[:3, 3]) for x, y in zip(a, b)])

    n = len(truth)
    segments = [(f"frames 1-{a.split}", slice(0, a.split)), (f"frames {a.split + 1}-{n}", slice(a.split, n))]
    print(f"{'':22}{'stereovo vs GT':>18}{'OpenCV vs GT':>16}{'stereovo vs OpenCV':>22}")
    for name, s in segments:
        print(f"{name}: mean per-frame rotation difference (deg)")
        print(f"{'':22}{rot_err(ours[s], truth[s]).mean():>18.4f}{rot_err(cv[s], truth[s]).mean():>16.4f}"
              f"{rot_err(ours[s], cv[s]).mean():>22.4f}")
    print("mean per-frame translation difference x, y, z (mm per ~1.2 m step)")
    for name, s in segments:
        fmt = lambda v: " ".join(f"{x:+5.1f}" for x in v.mean(0))  # noqa: E731
        print(f"  {name:20}{fmt(trans_err_mm(ours[s], truth[s])):>18}{fmt(trans_err_mm(cv[s], truth[s])):>16}"
              f"{fmt(trans_err_mm(ours[s], cv[s])):>22}")
    # Three-cornered hat (Grubbs): with three independent measurements of the same quantity,
    # the mean squared differences of the pairs give each one's own mean squared error.
    def rms(v):
        return float(np.sqrt(np.mean(v**2)))

    print("each one's own per-frame error, frames "
          f"{a.split + 1}-{n} (three-cornered hat over the pairwise RMS differences)")
    second = slice(a.split, n)
    for what, diff, unit in [("rotation", rot_err, "deg"),
                             ("translation", lambda x, y: np.linalg.norm(trans_err_mm(x, y), axis=1), "mm")]:
        d_sg, d_cg, d_sc = (rms(diff(x[second], y[second])) for x, y in [(ours, truth), (cv, truth), (ours, cv)])
        own = {
            "stereovo": (d_sg**2 + d_sc**2 - d_cg**2) / 2,
            "OpenCV": (d_cg**2 + d_sc**2 - d_sg**2) / 2,
            "ground truth (and what both estimators share)": (d_sg**2 + d_cg**2 - d_sc**2) / 2,
        }
        print(f"  {what} ({unit}): " + ", ".join(
            f"{k} {np.sqrt(v):.4f}" if v > 0 else f"{k} below resolution" for k, v in own.items()))
    print("per-frame yaw (deg, rotation about y) of the first segment: GT / stereovo / OpenCV")
    for i in range(a.split):
        print(f"  {i + 1:3d} {rotvec_deg(truth[i][:3, :3])[1]:+.3f} {rotvec_deg(ours[i][:3, :3])[1]:+.3f}"
              f" {rotvec_deg(cv[i][:3, :3])[1]:+.3f}")
    print("distant corners followed a -> b: median miss (du, dv) in px of each trajectory's prediction")
    last = len(gt) - 1
    q = max(a.split // 4, 1)
    windows = [(i, min(i + q, a.split)) for i in range(0, a.split, q)] + [
        (0, a.split), (a.split, 2 * a.split), (2 * a.split, 3 * a.split), (last - a.split, last)
    ]
    for s0, s1 in windows:
        if s1 > last:
            continue
        (mg, ms), count = far_point_miss(left, right, P0, rig.baseline, s0, s1, [gt, traj])
        print(f"  frames {s0:2d} -> {s1:2d} ({count} corners): ground truth ({mg[0]:+5.2f}, {mg[1]:+5.2f})"
              f"   stereovo ({ms[0]:+5.2f}, {ms[1]:+5.2f})")


if __name__ == "__main__":
    main()
