"""`stereovo` console script: the Rust CLI run through the extension module, plus `plot` and
`--plot FILE` (matplotlib, an optional extra) handled here."""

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
    ap.add_argument("--out", default="trajectory.png")
    a = ap.parse_args(argv)
    from .plot import plot_run

    print(f"wrote {plot_run(a.est, a.out, gt=a.gt, log=a.log)}")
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


def main(argv: Optional[List[str]] = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["plot"]:
        sys.exit(_plot_main(args[1:]))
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
        est = _take(args, "--out")
        if est is None:
            sys.exit("stereovo run: --out is required")
        log = _take(args, "--log") or str(tmp / "log.csv")
        code = _cli_main(["stereovo", *args, "--out", est, "--log", log])
        gt = None
    if code == 0:
        print(f"wrote {plot_run(est, plot, gt=gt, log=log)}")
    sys.exit(code)
