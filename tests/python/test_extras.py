"""Optional extras: plotting (matplotlib) and rerun logging (rerun-sdk); skipped when absent."""

import numpy as np
import pytest

import stereovo_rs as svo
from stereovo_rs._cli import main


def test_plot_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    seq = svo.synth.demo_sequence(4)
    vo = svo.StereoOdometry(seq.rig, svo.Params())
    for l, r in zip(seq.left, seq.right):
        vo.process(l, r)
    est = tmp_path / "est.txt"
    vo.save_trajectory(str(est))
    from stereovo_rs.plot import plot_run

    out = plot_run(est, tmp_path / "p.png", gt=None)
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gt = tmp_path / "gt.txt"
    np.savetxt(gt, seq.poses[:, :3, :].reshape(len(seq.poses), 12))
    with pytest.raises(SystemExit) as e:
        main(["plot", "--est", str(est), "--gt", str(gt), "--units", "cm", "--out", str(tmp_path / "q.png")])
    assert e.value.code == 0 and (tmp_path / "q.png").stat().st_size > out.stat().st_size


def test_trajectory_errors_split_the_drift_into_the_cameras_axes():
    from stereovo_rs.plot import trajectory_errors

    # Ground truth: 10 m straight ahead, then turned 90° left (yaw about -y) for 10 more.
    n = 21
    gt = np.tile(np.eye(4), (n, 1, 1))
    gt[:11, 2, 3] = np.arange(11.0)
    c, s = np.cos(np.radians(-90)), np.sin(np.radians(-90))
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # the camera's z now points to -x
    for i in range(11, n):
        gt[i, :3, :3] = turn
        gt[i, :3, 3] = [-(i - 10.0), 0.0, 10.0]
    est = gt.copy()
    # 1 cm to the right of the true camera per metre, plus 2 mm too long per metre.
    for i in range(n):
        r = gt[i, :3, :3]
        est[i, :3, 3] += r @ np.array([0.01 * i, 0.0, 0.002 * i])
    err = trajectory_errors(gt, est)
    np.testing.assert_allclose(err["distance"], np.arange(n, dtype=float))
    np.testing.assert_allclose(err["lateral"], 0.01 * np.arange(n), atol=1e-12)
    np.testing.assert_allclose(err["along"], 0.002 * np.arange(n), atol=1e-12)
    np.testing.assert_allclose(err["vertical"], 0.0, atol=1e-12)
    np.testing.assert_allclose(err["position"], np.hypot(0.01, 0.002) * np.arange(n), atol=1e-12)
    assert err["rotation_deg"].shape == (n - 1,) and np.all(err["rotation_deg"] < 1e-9)


def test_rerun_recording(tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "demo.rrd"
    with pytest.raises(SystemExit) as e:
        main(["demo", "--frames", "3", "--rerun", str(rrd), "--out", str(tmp_path / "t.txt")])
    assert e.value.code == 0
    assert rrd.stat().st_size > 50_000
    assert svo.load_trajectory(str(tmp_path / "t.txt")).shape == (3, 4, 4)


def test_points_and_load_image(tmp_path):
    seq = svo.synth.demo_sequence(2)
    est = svo.estimate_pose(seq.left[0], seq.right[0], seq.left[1], seq.right[1], seq.rig, svo.Params())
    assert est.points.shape == (est.num_inliers, 3) and np.all(est.points[:, 2] > 0)
    with pytest.raises(OSError):
        svo.load_image(str(tmp_path / "missing.png"))
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(svo.ImageDecodeError, match="bad.png"):
        svo.load_image(str(bad))


def test_missing_plot_extra_is_one_line(tmp_path, monkeypatch):
    # As if matplotlib were not installed: the command exits with the fix, no traceback.
    monkeypatch.setitem(__import__("sys").modules, "matplotlib", None)
    est = tmp_path / "est.txt"
    est.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(SystemExit) as e:
        main(["plot", "--est", str(est), "--out", str(tmp_path / "p.png")])
    assert str(e.value) == "stereovo: plotting needs matplotlib: pip install 'stereovo-rs[plot]'"
