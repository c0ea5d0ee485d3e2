#!/usr/bin/env python3
"""Times stereovo's stages against their OpenCV equivalents in one run, on the same images, and
prints ratios (OpenCV time / stereovo time: > 1 means stereovo is faster). Machines here are
shared and noisy: read the ratios, not the milliseconds.

    python benches/compare_opencv.py [--threads-opencv 1] [--repeats 15]

Needs numpy, opencv-python(-headless) and the stereovo_rs package. Images: the KITTI subset
($STEREOVO_KITTI_DIR or ../shared/data/...) when present, and a rendered 1392x1040 pair from the
paper's toed-in rig: the rectification warp, then Harris and NCC (the paper rig's derived
914 px disparity range) on the rectified pair. Last, whole frames of both rigs on one thread
and on two (the issue's 2-thread target is a ratio of these).
"""

import argparse
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

import stereovo_rs as svo
from stereovo_rs import _stereovo_rs

stages = _stereovo_rs._stages


def timeit(fn, repeats, inner=1):
    """Median ms per repetition of fn (which itself runs `inner` repetitions)."""
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) / inner)
    return statistics.median(ts) * 1e3


INNER = 10


def opencv_ncc(left, right, pts, dmax, r):
    out = []
    for x, y in pts:
        lo = max(x - dmax, r)
        hi = x - 1
        if hi - lo < 2 or y < r or y + r >= left.shape[0]:
            out.append(np.nan)
            continue
        tmpl = left[y - r : y + r + 1, x - r : x + r + 1]
        strip = right[y - r : y + r + 1, lo - r : hi + r + 1]
        res = cv2.matchTemplate(strip, tmpl, cv2.TM_CCOEFF_NORMED)
        _, best, _, loc = cv2.minMaxLoc(res)
        out.append(x - (lo + loc[0]))
    return np.array(out)


def ncc_rows(rows, left, right, corners, dmax, repeats):
    """NCC stereo rows for 100, 300 and all corners over a `dmax` px range, 11x11 patches."""
    pts = [(int(x), int(y)) for x, y, _ in corners]
    for n in sorted({min(100, len(pts)), min(300, len(pts)), len(pts)}):
        p = pts[:n]
        t_s = timeit(lambda: stages.stereo_match(left, right, p, dmax, 5, False, INNER), repeats, INNER)
        t_l = timeit(lambda: stages.stereo_match(left, right, p, dmax, 5, True, INNER), repeats, INNER)
        t_c = timeit(lambda: opencv_ncc(left, right, p, dmax, 5), repeats)
        size = f"{left.shape[1]}x{left.shape[0]}"
        rows.append((f"NCC stereo {size}, {len(p)} features, {dmax} px, 11x11", t_s, "cv2.matchTemplate per feature", t_c))
        rows.append(("  same + left-right check (2 searches)", t_l, "(OpenCV: forward only)", t_c))


def frame_times(rig, lefts, rights, threads, repeats):
    """Seconds of StereoOdometry.process for each frame of the sequence but the first (which
    detects from scratch), `repeats` times over, with `threads` worker threads (the result is
    the same): one list per frame."""
    p = svo.Params()
    p.threads = threads
    ts = [[] for _ in lefts[1:]]
    for _ in range(repeats):
        vo = svo.StereoOdometry(rig, p)
        vo.process(lefts[0], rights[0])
        for k, (left, right) in enumerate(zip(lefts[1:], rights[1:])):
            t = time.perf_counter()
            vo.process(left, right)
            ts[k].append(time.perf_counter() - t)
    return ts


# One-thread and two-thread runs alternate this many times: the host's drift hits both, and
# the spread of the alternations' ratios shows how much of it there was.
ALTERNATIONS = 5


def frame_rows(kdir, repeats):
    """Whole frames, one thread against two: (name, 1-thread ms, 2-thread ms, lowest and
    highest ratio of one alternation, 1-thread and 2-thread best ms). The times are medians
    over every frame of every replay, what a run on this host sees; "best" takes each frame's
    fastest replay first (the median of those), what the code costs when the host leaves it
    alone: a shared host stalls a two-thread frame whenever either of its cores is taken."""
    out = []
    seq = svo.synth.paper_rover(12)
    out.append(("paper rig 1392x1040 (rendered, 12 frames)", seq.rig, seq.left, seq.right))
    if (kdir / "image_l/000000.png").exists():
        names = sorted((kdir / "image_l").glob("*.png"))[:12]
        lefts = [cv2.imread(str(n), cv2.IMREAD_GRAYSCALE) for n in names]
        rights = [cv2.imread(str(kdir / "image_r" / n.name), cv2.IMREAD_GRAYSCALE) for n in names]
        h, w = lefts[0].shape
        rig = svo.StereoRig.from_file(kdir / "calib.txt", image_size=(w, h))
        out.append(("KITTI 1226x370 (first 12 frames)", rig, lefts, rights))
    rows = []
    for name, rig, lefts, rights in out:
        one, two = [[] for _ in lefts[1:]], [[] for _ in lefts[1:]]
        ratios = []
        for _ in range(ALTERNATIONS):
            a = frame_times(rig, lefts, rights, 1, max(1, repeats // 5))
            b = frame_times(rig, lefts, rights, 2, max(1, repeats // 5))
            ratios.append(statistics.median(sum(b, [])) / statistics.median(sum(a, [])))
            for k in range(len(a)):
                one[k] += a[k]
                two[k] += b[k]
        med = [statistics.median(sum(x, [])) * 1e3 for x in (one, two)]
        best = [statistics.median(min(t) for t in x) * 1e3 for x in (one, two)]
        rows.append((name, med[0], med[1], min(ratios), max(ratios), best[0], best[1]))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads-opencv", type=int, default=1, help="cv2.setNumThreads (1 = same single core as stereovo's kernels)")
    ap.add_argument("--repeats", type=int, default=15)
    a = ap.parse_args()
    cv2.setNumThreads(a.threads_opencv)
    kdir = Path(os.environ.get("STEREOVO_KITTI_DIR", Path(__file__).resolve().parents[1] / ".." / "shared/data/kitti_odometry/KITTI_sequence_1"))
    rows = []
    if (kdir / "image_l/000000.png").exists():
        left = cv2.imread(str(kdir / "image_l/000000.png"), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(kdir / "image_r/000000.png"), cv2.IMREAD_GRAYSCALE)
        src = "KITTI 1226x370"
    else:
        seq = svo.synth.demo_sequence(2)
        left, right = seq.left[0], seq.right[0]
        src = f"synthetic {left.shape[1]}x{left.shape[0]}"
    # Harris: stereovo's response + NMS + bucketing vs cv2.cornerHarris alone (7x7 window ~ our
    # Gaussian sigma 1, radius 3; Sobel 3; k = 0.04).
    t_s = timeit(lambda: stages.harris(left, repeats=INNER), a.repeats, INNER)
    t_c = timeit(lambda: [cv2.cornerHarris(left, 7, 3, 0.04) for _ in range(INNER)], a.repeats, INNER)
    rows.append((f"Harris response + NMS ({src})", t_s, "cv2.cornerHarris alone", t_c))
    ncc_rows(rows, left, right, stages.harris(left), 256, a.repeats)
    # Rectification warp of a raw toed-in 1392x1040 pair.
    rig = svo.synth.paper_rig()
    raw = svo.synth.render_paper_scene(np.eye(4)[None], supersample=1)
    rl, rr = raw.left[0], raw.right[0]
    mxl, myl, mxr, myr = stages.rectify_maps(rig)
    # The Rust call builds its maps once, then warps: time 1 and INNER + 1 warps, take the difference.
    t_build = timeit(lambda: stages.rectify(rig, rl, rr, 1), 5)
    t_many = timeit(lambda: stages.rectify(rig, rl, rr, INNER + 1), 5)
    t_s = (t_many - t_build) / INNER
    t_c = timeit(lambda: [(cv2.remap(rl, mxl, myl, cv2.INTER_LINEAR), cv2.remap(rr, mxr, myr, cv2.INTER_LINEAR)) for _ in range(INNER)], a.repeats, INNER)
    rows.append(("rectification warp, 1392x1040 pair", t_s, "cv2.remap x2 (float maps)", t_c))
    # The paper's rig after rectification: Harris (its derived 90 px buckets) and NCC over
    # its derived 914 px disparity range.
    pl, pr = stages.rectify(rig, rl, rr, 1)
    t_s = timeit(lambda: stages.harris(pl, bucket_size=90, repeats=INNER), a.repeats, INNER)
    t_c = timeit(lambda: [cv2.cornerHarris(pl, 7, 3, 0.04) for _ in range(INNER)], a.repeats, INNER)
    rows.append(("Harris response + NMS (paper rig 1392x1040)", t_s, "cv2.cornerHarris alone", t_c))
    ncc_rows(rows, pl, pr, stages.harris(pl, bucket_size=90), 914, a.repeats)
    print(f"OpenCV {cv2.__version__}, cv2 threads {cv2.getNumThreads()}, median of {a.repeats}")
    print(f"{'stage':58s} {'stereovo ms':>12s} {'OpenCV equivalent':>30s} {'OpenCV ms':>10s} {'ratio':>7s}")
    for name, ts, cname, tc in rows:
        print(f"{name:58s} {ts:12.3f} {cname:>30s} {tc:10.3f} {tc / ts:7.2f}")
    print()
    print("Whole frames (StereoOdometry.process, default Params): two threads against one")
    print(f"(medians over {ALTERNATIONS} alternations; range: the alternations' own ratios; best: each frame's fastest replay)")
    print(f"{'sequence':44s} {'1 thread ms':>12s} {'2 threads ms':>13s} {'2 / 1':>7s} {'range':>11s} {'best 1 / 2 ms':>14s} {'best 2 / 1':>11s}")
    for name, t1, t2, lo, hi, b1, b2 in frame_rows(kdir, a.repeats):
        print(f"{name:44s} {t1:12.3f} {t2:13.3f} {t2 / t1:7.2f} {lo:5.2f}-{hi:4.2f} {b1:6.2f} / {b2:5.2f} {b2 / b1:11.2f}")


if __name__ == "__main__":
    main()
