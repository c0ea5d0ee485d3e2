"""The Python API on the synthetic renderer: conventions, results, errors."""

import numpy as np
import pytest

import stereovo_rs as svo


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


@pytest.fixture(scope="module")
def yaw_case():
    name, motion = svo.synth.paper_cases()[2]
    seq = svo.synth.render_paper_scene(np.stack([np.eye(4), motion]))
    return seq


def test_paper_camera_from_physical():
    cam = svo.Camera.from_physical(focal_length=0.85, pixel_width=0.465e-3, pixel_height=0.465e-3, width=1392, height=1040)
    assert cam.fx == pytest.approx(1827.957, abs=1e-3)
    assert (cam.cx, cam.cy) == (695.5, 519.5)
    assert "Camera(" in repr(cam)


def test_defaults_come_from_rust_and_are_mutable():
    p = svo.Params()
    # Pixel ranges are derived from the rig unless set: None until resolved.
    assert p.stereo.max_disparity is None and p.harris.bucket_size is None
    assert p.scene.min_depth_baselines == 2.0 and p.check.enabled is True
    vo = svo.StereoOdometry(svo.synth.paper_rig(), p)
    # f / 2 baselines for the paper's rig (f = 1828 px), and 90 px buckets on 1392x1040.
    assert vo.params.stereo.max_disparity == 914 and vo.params.harris.bucket_size == 90
    assert vo.params.stereo.max_disparity == svo.Params.paper_rig().stereo.max_disparity
    assert "max_disparity=None" in repr(p.stereo) and "enabled=True" in repr(p.check)
    p.stereo.max_disparity = 300
    assert p.stereo.max_disparity == 300
    assert svo.Params.paper_quest().motion.refine is False
    p.stereo.max_disparity = 0
    with pytest.raises(ValueError, match="max_disparity"):
        p.validate()


def test_estimate_pose_yaw(yaw_case):
    seq = yaw_case
    est = svo.estimate_pose(seq.left[0], seq.right[0], seq.left[1], seq.right[1], seq.rig, svo.Params())
    assert est.ok and est.status == "ok"
    gt = seq.poses[1]
    # Measured: 0.004 cm / 0.002 deg; bound from the targets.
    assert np.linalg.norm(est.pose[:3, 3] - gt[:3, 3]) < 0.02
    d = np.linalg.inv(gt[:3, :3]) @ est.pose[:3, :3]
    assert np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))) < 0.01
    # Conventions: pose is the inverse of the motion; P_cur = R P_ref + t.
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = est.rotation, est.translation
    np.testing.assert_allclose(np.linalg.inv(m), est.pose, atol=1e-12)
    w, x, y, z = est.quaternion
    assert w >= 0 and abs(w * w + x * x + y * y + z * z - 1) < 1e-12
    assert len(est.euler_deg) == 3
    assert est.num_inliers <= est.num_matches
    assert "PoseEstimate(status=\"ok\"" in repr(est)


def test_rgb_input_is_converted(yaw_case):
    seq = yaw_case
    rgb = [np.repeat(im[:, :, None], 3, axis=2) for im in (seq.left[0], seq.right[0], seq.left[1], seq.right[1])]
    est = svo.estimate_pose(*rgb, seq.rig, svo.Params())
    assert est.ok


def test_quest_matches_rotation():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(20, 3))
    for deg in (0.0, 30.0, 179.9):
        r = rot_z(deg)
        w, x, y, z = svo.quest(v @ r.T, v)
        assert w >= 0
        assert np.degrees(2 * np.arctan2(np.linalg.norm([x, y, z]), w)) == pytest.approx(deg, abs=1e-6)


def test_odometry_on_demo_and_trajectory_files(tmp_path):
    seq = svo.synth.demo_sequence(6)
    vo = svo.StereoOdometry(seq.rig, svo.Params())
    assert vo.process(seq.left[0], seq.right[0]) is None
    for l, r in zip(seq.left[1:], seq.right[1:]):
        est = vo.process(l, r)
        assert est is not None and est.ok
    traj = vo.trajectory
    assert traj.shape == (6, 4, 4)
    ev = svo.evaluate(seq.poses, traj)
    # Measured on the demo: ~0.03 % drift, ~0.001 deg/frame.
    assert ev.final_drift_percent < 0.5
    assert ev.mean_rpe_rotation_deg < 0.01
    for fmt in ("kitti", "tum"):
        p = tmp_path / f"traj.{fmt}"
        vo.save_trajectory(str(p), format=fmt)
        np.testing.assert_allclose(svo.load_trajectory(str(p)), traj, atol=1e-6)
        # The module function writes the same file from the poses alone.
        q = tmp_path / f"poses.{fmt}"
        svo.save_trajectory(str(q), traj, format=fmt)
        assert q.read_text() == p.read_text()
    assert vo.statuses == ["ok"] * 6
    # One pose without copying the trajectory.
    assert np.array_equal(vo.pose(), traj[-1]) and np.array_equal(vo.pose(2), traj[2])
    with pytest.raises(IndexError, match="of a trajectory of 6 frames"):
        vo.pose(6)
    with pytest.raises(ValueError, match="format"):
        svo.save_trajectory(str(tmp_path / "x"), traj, format="csv")


def test_bad_inputs_raise_typed_errors(yaw_case):
    seq = yaw_case
    rig = seq.rig
    good = seq.left[0]
    with pytest.raises(TypeError, match="uint8"):
        svo.estimate_pose(good.astype(np.float32), good, good, good, rig)
    with pytest.raises(ValueError, match="calibration says"):
        svo.estimate_pose(good[:100], good[:100], good[:100], good[:100], rig)
    with pytest.raises(ValueError, match="shape"):
        svo.estimate_pose(np.zeros((4, 4, 4, 4), np.uint8), good, good, good, rig)
    with pytest.raises(ValueError, match="baseline"):
        svo.StereoRig.rectified(np.eye(3), 0.0, 100, 100)
    with pytest.raises(ValueError, match="focal"):
        svo.Camera.from_physical(0.0, 1.0, 1.0, 100, 100)
    bad_t = np.eye(4)
    bad_t[0, 0] = 2.0
    cam = rig.left
    with pytest.raises(ValueError, match="orthonormal"):
        svo.StereoRig(cam, cam, bad_t)
    with pytest.raises(OSError):
        svo.StereoRig.from_file("/nonexistent/calib.txt", image_size=(10, 10))
    assert issubclass(svo.EstimationError, svo.StereoVOError)
    assert issubclass(svo.StereoVOError, RuntimeError)


def test_blank_frame_gives_status_not_garbage(yaw_case):
    seq = yaw_case
    black = np.zeros_like(seq.left[0])
    est = svo.estimate_pose(seq.left[0], seq.right[0], black, black, seq.rig, svo.Params())
    assert not est.ok and est.status == "lost"
    # The typed failure beside the words: which frame, with its count.
    assert est.failure == "few_features" and "stereo features in the current frame" in est.reason
    np.testing.assert_allclose(est.pose, np.eye(4))
    assert est.covariance is None


def test_covariance_is_a_covariance_of_the_right_size(yaw_case):
    seq = yaw_case
    est = svo.estimate_pose(seq.left[0], seq.right[0], seq.left[1], seq.right[1], seq.rig, svo.Params())
    c = est.covariance
    assert c is not None and c.shape == (6, 6)
    np.testing.assert_allclose(c, c.T, rtol=1e-9, atol=1e-30)
    assert np.linalg.eigvalsh(c).min() > 0
    # The error it describes: pose_true = pose @ exp(xi), xi = (t, rotation vector).
    truth = np.linalg.inv(seq.poses[0]) @ seq.poses[1]
    d = np.linalg.inv(est.pose) @ truth
    sig_t = np.sqrt(np.trace(c[:3, :3]))
    # Measured on this pair: translation error 1.2x sigma, rotation 0.75x, NEES 6.5 (6 for a
    # consistent covariance). 10 sigma leaves room for other pairs' correlated image errors.
    assert np.linalg.norm(d[:3, 3]) < 10 * sig_t
    p = svo.Params()
    p.motion.refine = False
    est = svo.estimate_pose(seq.left[0], seq.right[0], seq.left[1], seq.right[1], seq.rig, p)
    assert est.ok and est.covariance is None


def test_swapped_toed_in_cameras_raise_naming_the_fix(yaw_case):
    # On a toed-in rig each image is warped by the other camera's rectification, so the
    # disparities are not simply negated; the pair fits much better exchanged, which names it.
    seq = yaw_case
    vo = svo.StereoOdometry(seq.rig)
    with pytest.raises(ValueError, match="look swapped.*swap the left and right"):
        vo.process(seq.right[0], seq.left[0])
    with pytest.raises(ValueError, match="look swapped"):
        svo.estimate_pose(seq.right[0], seq.left[0], seq.right[1], seq.left[1], seq.rig)


def test_calibration_health_self_check_and_skipped_frames(yaw_case):
    seq = yaw_case
    vo = svo.StereoOdometry(seq.rig)
    assert vo.calibration_health is None
    vo.process(seq.left[0], seq.right[0])
    h = vo.calibration_health
    assert h is not None and h.warning is None and vo.warnings == []
    assert abs(h.row_offset_px) < 0.1 and h.matches > 50, repr(h)
    vo.skip_frame()
    est = vo.process(seq.left[1], seq.right[1])
    assert est is not None and est.ok, repr(est)
    assert isinstance(est.check, svo.SelfCheck) and "retried=" in repr(est.check)
    # A clean render: nothing fired, so no rival either (the repr names it).
    assert est.check.rival is False and "rival=False" in repr(est.check)
    assert est.check.thin_translation is False and "thin_translation=False" in repr(est.check)
    assert vo.statuses == ["ok", "lost", "ok"] and len(vo) == 3


def test_paper_rover_gives_the_same_path_on_one_thread_and_on_two():
    seq = svo.synth.paper_rover(3)
    assert seq.left[0].shape == (1040, 1392)
    paths = []
    for threads in (1, 2):
        p = svo.Params()
        p.threads = threads
        vo = svo.StereoOdometry(seq.rig, p)
        for l, r in zip(seq.left, seq.right):
            vo.process(l, r)
        assert vo.statuses == ["ok"] * 3
        paths.append(vo.trajectory)
    # The pool only changes who computes what, never the arithmetic: bit-identical.
    assert np.array_equal(paths[0], paths[1])
    ev = svo.evaluate(seq.poses, paths[0])
    # Measured: under 0.1 % of the 6 cm driven (the rendered rover's 12-frame drift is 0.03 %).
    assert ev.final_drift_percent < 0.5
