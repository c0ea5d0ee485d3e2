"""Our trajectory files and metrics against `evo` (PyPI): evo_ape must read our output and agree
with our ATE RMSE; evo's per-frame RPE must agree with our mean per-frame rotation error."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import stereovo_rs as svo

evo_metrics = pytest.importorskip("evo.core.metrics", reason="evo is a test dependency (pip install evo)")
from evo.tools import file_interface  # noqa: E402


def evo_ape_rmse(gt: Path, est: Path, fmt: str) -> float:
    exe = shutil.which("evo_ape") or str(Path(sys.executable).parent / "evo_ape")
    out = subprocess.run([exe, fmt, str(gt), str(est)], check=True, capture_output=True, text=True).stdout
    return float(re.search(r"rmse\s+([0-9.eE+-]+)", out).group(1))


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("evo")
    seq = svo.synth.demo_sequence(8)
    vo = svo.StereoOdometry(seq.rig, svo.Params())
    for l, r in zip(seq.left, seq.right):
        vo.process(l, r)
    return d, seq, vo


@pytest.mark.parametrize("fmt", ["kitti", "tum"])
def test_evo_reads_our_files_and_agrees(demo_run, fmt):
    d, seq, vo = demo_run
    est = d / f"est.{fmt}"
    gt = d / f"gt.{fmt}"
    vo.save_trajectory(str(est), format=fmt)
    # Ground truth written independently of our writer, in the same format.
    lines = []
    for i, T in enumerate(seq.poses):
        if fmt == "kitti":
            lines.append(" ".join(f"{v:.9e}" for v in T[:3, :].ravel()))
        else:
            from scipy.spatial.transform import Rotation

            x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
            lines.append(f"{i:.6f} {T[0, 3]:.9f} {T[1, 3]:.9f} {T[2, 3]:.9f} {x:.9f} {y:.9f} {z:.9f} {w:.9f}")
    gt.write_text("\n".join(lines) + "\n")
    ours = svo.evaluate(svo.load_trajectory(str(gt)), svo.load_trajectory(str(est)))
    assert evo_ape_rmse(gt, est, fmt) == pytest.approx(ours.ate_rmse, rel=1e-3, abs=1e-6)


def test_evo_rpe_matches_ours_on_kitti(tmp_path):
    from conftest import kitti_dir

    k = kitti_dir()
    rig = svo.StereoRig.from_file(str(k / "calib.txt"), image_size=(1226, 370))
    from stereovo_rs._stereovo_rs import _cli_main

    est = tmp_path / "est.txt"
    assert _cli_main(["stereovo", "run", "--calib", str(k / "calib.txt"), "--left", str(k / "image_l"),
                      "--right", str(k / "image_r"), "--out", str(est), "--quiet"]) == 0
    ours = svo.evaluate(svo.load_trajectory(str(k / "poses.txt")), svo.load_trajectory(str(est)))
    ref = file_interface.read_kitti_poses_file(str(k / "poses.txt"))
    e = file_interface.read_kitti_poses_file(str(est))
    rpe = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=evo_metrics.Unit.frames)
    rpe.process_data((ref, e))
    assert rpe.get_statistic(evo_metrics.StatisticsType.mean) == pytest.approx(ours.mean_rpe_rotation_deg, rel=1e-3)
    # Frame by frame too (the file's 9 digits limit the agreement on the smallest errors).
    np.testing.assert_allclose(rpe.error, ours.rpe_rotation_deg, rtol=1e-3, atol=1e-5)
    assert evo_ape_rmse(k / "poses.txt", est, "kitti") == pytest.approx(ours.ate_rmse, rel=1e-3)
    assert rig.baseline == pytest.approx(0.53715, abs=1e-4)


def test_evo_agrees_on_a_frame_range(demo_run):
    """evaluate(start=, end=) re-bases both trajectories on `start`: evo's APE after
    reduce_to_ids + align_origin computes the same thing, and its RPE over the range too."""
    d, seq, vo = demo_run
    est_path, gt_path = d / "est_range.txt", d / "gt_range.txt"
    vo.save_trajectory(str(est_path), format="kitti")
    np.savetxt(gt_path, np.asarray(seq.poses)[:, :3, :].reshape(-1, 12), fmt="%.12e")
    ours = svo.evaluate(svo.load_trajectory(str(gt_path)), svo.load_trajectory(str(est_path)), start=2, end=6)
    assert ours.frames == 5
    ref = file_interface.read_kitti_poses_file(str(gt_path))
    est = file_interface.read_kitti_poses_file(str(est_path))
    ref.reduce_to_ids(list(range(2, 7)))
    est.reduce_to_ids(list(range(2, 7)))
    est.align_origin(ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert ape.get_statistic(evo_metrics.StatisticsType.rmse) == pytest.approx(ours.ate_rmse, rel=1e-3, abs=1e-9)
    rpe = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=evo_metrics.Unit.frames)
    rpe.process_data((ref, est))
    assert rpe.get_statistic(evo_metrics.StatisticsType.mean) == pytest.approx(ours.mean_rpe_rotation_deg, rel=1e-3)
    full = svo.evaluate(svo.load_trajectory(str(gt_path)), svo.load_trajectory(str(est_path)))
    np.testing.assert_allclose(ours.rpe_rotation_deg, full.rpe_rotation_deg[2:6], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ours.rpe_translation, full.rpe_translation[2:6], rtol=1e-6, atol=1e-12)
    with pytest.raises(ValueError, match="frame range"):
        svo.evaluate(seq.poses, vo.trajectory, start=6, end=6)
