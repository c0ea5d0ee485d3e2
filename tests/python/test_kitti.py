"""On the real KITTI subset through the Python entry point of the CLI; loose bounds that catch
regressions (the targets and the measured table live in scripts/kitti_eval.sh and the README)."""

import numpy as np
import pytest

import stereovo_rs as svo
from stereovo_rs._stereovo_rs import _cli_main

from conftest import kitti_dir


def test_kitti_run_and_eval(tmp_path):
    d = kitti_dir()
    out = tmp_path / "est.txt"
    rc = _cli_main(["stereovo", "run", "--calib", str(d / "calib.txt"), "--left", str(d / "image_l"),
                    "--right", str(d / "image_r"), "--out", str(out), "--quiet", "--log", str(tmp_path / "log.csv")])
    assert rc == 0
    est = svo.load_trajectory(str(out))
    gt = svo.load_trajectory(str(d / "poses.txt"))
    assert est.shape == gt.shape == (51, 4, 4)
    ev = svo.evaluate(gt, est)
    # Measured: ~0.96 % drift, 0.042 deg/frame; bounds are ~2x looser to catch regressions only.
    assert ev.final_drift_percent < 2.0
    assert ev.mean_rpe_rotation_deg < 0.08
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert rows[0].startswith("frame,status")
    assert all(",ok," in r for r in rows[2:]), "every frame should track"


def test_kitti_swapped_cameras_raise_naming_the_fix():
    d = kitti_dir()
    rig = svo.StereoRig.from_file(str(d / "calib.txt"), image_size=(1226, 370))
    left = svo.load_image(str(sorted((d / "image_l").iterdir())[0]))
    right = svo.load_image(str(sorted((d / "image_r").iterdir())[0]))
    vo = svo.StereoOdometry(rig)
    with pytest.raises(ValueError, match="look swapped.*swap"):
        vo.process(right, left)
    vo = svo.StereoOdometry(rig)
    vo.process(left, right)
    h = vo.calibration_health
    # Measured on frame 0: rows agree to a few hundredths of a pixel.
    assert h is not None and h.warning is None and abs(h.row_offset_px) < 0.2, repr(h)
