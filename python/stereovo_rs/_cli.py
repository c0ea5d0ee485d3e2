"""`stereovo` console script: the Rust CLI run through the extension module, plus `plot`,
`--plot FILE` (matplotlib), `--rerun FILE.rrd` (rerun-sdk), `ros2` (rclpy), `batch` and
`batch-compare` (processes or Ray), handled here."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import List, Optional

from ._stereovo_rs import _cli_main


def _plot_main(argv: List[str]) -> int:
    ap = argparse.ArgumentParser(prog="stereovo plot", description="Draw a trajectory (needs matplotlib).")
    ap.add_argument("--est", required=True, help="estimated trajectory (KITTI or TUM)")
    ap.add_argument("--gt", help="ground-truth trajectory")
    ap.add_argument("--log", help="per-frame CSV from `stereovo run --log`")
    ap.add_argument("--out", default="trajectory.png", help="image to write (PNG, SVG or PDF; default trajectory.png)")
    ap.add_argument("--units", default="trajectory units", help="axis unit label: the calibration's (m for KITTI, cm for the paper's rig)")
    ap.add_argument("--title", help="figure title")
    a = ap.parse_args(argv)
    from . import StereoVOError
    from .plot import plot_run

    try:
        wrote = plot_run(a.est, a.out, gt=a.gt, log=a.log, title=a.title, units=a.units)
    except (StereoVOError, ValueError, OSError) as e:
        print(f"stereovo plot: {e}", file=sys.stderr)
        return 2
    print(f"wrote {wrote}")
    return 0


def _take(argv: List[str], flag: str) -> Optional[str]:
    """Removes `flag VALUE` (or `flag=VALUE`) from argv and returns VALUE."""
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            v = argv[i + 1]
            del argv[i : i + 2]
            return v
        if a.startswith(flag + "="):
            del argv[i]
            return a.split("=", 1)[1]
    return None


def _rerun_main(args: List[str], out_rrd: str) -> int:
    """`demo`/`run` with --rerun: the odometry runs here through the API so that every frame's
    cameras, images and 3-D points can be logged."""
    from . import Params, StereoRig, load_image, load_trajectory, synth
    from .viz import record_rerun

    if args[0] == "demo":
        ap = argparse.ArgumentParser(prog="stereovo demo --rerun")
        ap.add_argument("--frames", type=int, default=16)
        ap.add_argument("--out")
        a, _ = ap.parse_known_args(args[1:])
        seq = synth.demo_sequence(a.frames)
        vo = record_rerun(zip(seq.left, seq.right), seq.rig, out_rrd, Params(), gt=seq.poses)
    else:
        ap = argparse.ArgumentParser(prog="stereovo run --rerun")
        for f in ("--calib", "--left", "--right", "--out"):
            ap.add_argument(f, required=True)
        ap.add_argument("--calib-format")
        ap.add_argument("--calib-right")
        ap.add_argument("--gt")
        ap.add_argument("--max-frames", type=int)
        a, _ = ap.parse_known_args(args[1:])
        exts = (".png", ".pgm", ".ppm", ".pnm")
        lefts = sorted(p for p in Path(a.left).iterdir() if p.suffix.lower() in exts)
        rights = sorted(p for p in Path(a.right).iterdir() if p.suffix.lower() in exts)
        if a.max_frames:
            lefts, rights = lefts[: a.max_frames], rights[: a.max_frames]
        first = load_image(str(lefts[0]))
        if a.calib_right:
            rig = StereoRig.from_ros(a.calib, a.calib_right)
        else:
            rig = StereoRig.from_file(a.calib, format=a.calib_format, image_size=(first.shape[1], first.shape[0]))
        gt = load_trajectory(a.gt) if a.gt else None
        frames = ((load_image(str(l)), load_image(str(r))) for l, r in zip(lefts, rights))
        vo = record_rerun(frames, rig, out_rrd, gt=gt)
    if a.out:
        vo.save_trajectory(a.out)
        print(f"wrote {a.out}")
    print(f"wrote {out_rrd} ({len(vo)} frames; statuses: {sorted(set(vo.statuses))}); open it with `rerun {out_rrd}`")
    return 0


def main(argv: Optional[List[str]] = None) -> None:
    try:
        _main(argv)
    except ImportError as e:
        # A missing optional extra: one line that names the fix, not a traceback.
        sys.exit(f"stereovo: {e}")


def _main(argv: Optional[List[str]]) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["plot"]:
        sys.exit(_plot_main(args[1:]))
    if args[:1] == ["batch"]:
        from .batch import main as batch_main

        sys.exit(batch_main(args[1:]))
    if args[:1] == ["batch-compare"]:
        from .batch import compare_main

        sys.exit(compare_main(args[1:]))
    if args[:1] == ["ros2"]:
        from .ros2 import main as ros2_main

        sys.exit(ros2_main(args[1:]))
    rrd = _take(args, "--rerun") if args[:1] in (["run"], ["demo"]) else None
    if rrd is not None:
        sys.exit(_rerun_main(args, rrd))
    plot = _take(args, "--plot") if args[:1] in (["run"], ["demo"]) else None
    if plot is None:
        sys.exit(_cli_main(["stereovo", *args]))
    from .plot import plot_run

    tmp = Path(tempfile.mkdtemp(prefix="stereovo-plot-"))
    if args[0] == "demo":
        est = _take(args, "--out") or str(tmp / "est.txt")
        gt = _take(args, "--gt-out") or str(tmp / "gt.txt")
        code = _cli_main(["stereovo", *args, "--out", est, "--gt-out", gt])
        log = None
    else:
        given = _take(args, "--out")
        if given is None:
            sys.exit("stereovo run: --out is required")
        est = given
        log = _take(args, "--log") or str(tmp / "log.csv")
        code = _cli_main(["stereovo", *args, "--out", est, "--log", log])
        gt = None
    if code == 0:
        print(f"wrote {plot_run(est, plot, gt=gt, log=log)}")
    sys.exit(code)
