"""Hard scenes and bad input: every failure is a status or a typed error, never a crash or a
silent garbage pose; the sequence goes on."""

import numpy as np
import pytest

import stereovo_rs as svo


@pytest.fixture(scope="module")
def seq():
    return svo.synth.demo_sequence(6)


def rel(a, b):
    return np.linalg.inv(a) @ b


def rot_err_deg(a, b):
    d = np.linalg.inv(a[:3, :3]) @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))))


def box_blur(img, k):
    out = img.astype(np.float32)
    for axis in (0, 1):
        acc = np.zeros_like(out)
        for s in range(-(k // 2), k // 2 + 1):
            acc += np.roll(out, s, axis=axis)
        out = acc / k
    return out.round().astype(np.uint8)


def brick_wall(h, w, shift):
    """A perfectly periodic texture: every patch has many equally good matches."""
    y, x = np.mgrid[0:h, 0:w]
    x = x + shift
    bricks = ((x // 24 + (y // 12) % 2 * 12 // 12) % 2) * 120 + 60
    mortar = ((x % 24) < 2) | ((y % 12) < 2)
    return np.where(mortar, 230, bricks).astype(np.uint8)


P = svo.Params()


def estimate(seq, cur_l, cur_r, ref=0):
    return svo.estimate_pose(seq.left[ref], seq.right[ref], cur_l, cur_r, seq.rig, P)


@pytest.mark.parametrize("name", ["black", "saturated", "uniform", "noise"])
def test_textureless_or_noise_frames_report_lost_or_bounded(seq, name):
    h, w = seq.left[0].shape
    rng = np.random.default_rng(0)
    img = {
        "black": np.zeros((h, w), np.uint8),
        "saturated": np.full((h, w), 255, np.uint8),
        "uniform": np.full((h, w), 128, np.uint8),
        "noise": rng.integers(0, 256, (h, w), dtype=np.uint8),
    }[name]
    other = rng.integers(0, 256, (h, w), dtype=np.uint8) if name == "noise" else img
    est = estimate(seq, img, other)
    assert not est.ok, f"{name}: {est}"
    assert est.status in ("lost", "few_matches", "degenerate")
    assert est.reason and est.failure is not None
    np.testing.assert_allclose(est.pose, np.eye(4))


def test_repeated_texture_is_not_trusted():
    h, w = 480, 640
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    rig = svo.StereoRig.rectified(K, 0.1, w, h)
    l0, r0 = brick_wall(h, w, 0), brick_wall(h, w, 20)
    l1, r1 = brick_wall(h, w, 5), brick_wall(h, w, 25)
    est = svo.estimate_pose(l0, r0, l1, r1, rig)
    # A periodic wall has no unique stereo or temporal match: uniqueness checks reject them.
    assert not est.ok and est.status in ("lost", "few_matches", "degenerate"), est


def test_left_right_swap_is_rejected(seq):
    # A swap is wrong input, not a hard frame: an error that names the fix, never a pose.
    with pytest.raises(ValueError, match="look swapped.*swap the left and right"):
        svo.estimate_pose(seq.right[0], seq.left[0], seq.right[1], seq.left[1], seq.rig, P)


def test_duplicated_frame_gives_zero_motion(seq):
    est = estimate(seq, seq.left[0], seq.right[0])
    assert est.ok
    # Measured: exactly identity (the same pixels match at zero shift).
    assert np.linalg.norm(est.translation) < 1e-3 and rot_err_deg(np.eye(4), est.pose) < 1e-3


def test_dropped_frames_and_large_motion_stay_accurate(seq):
    # Frame 0 -> frame 5 is five times the usual step (10 cm, 1.5 deg).
    est = estimate(seq, seq.left[5], seq.right[5])
    assert est.ok
    gt = rel(seq.poses[0], seq.poses[5])
    assert np.linalg.norm(est.pose[:3, 3] - gt[:3, 3]) < 0.05
    assert rot_err_deg(gt, est.pose) < 0.05


def test_motion_blur_is_bounded(seq):
    est = estimate(seq, box_blur(seq.left[1], 7), box_blur(seq.right[1], 7))
    gt = rel(seq.poses[0], seq.poses[1])
    if est.ok:
        # Measured with a 7-px box blur: ~0.01 cm, ~0.005 deg. Bound: 10x the clean error bound.
        assert np.linalg.norm(est.pose[:3, 3] - gt[:3, 3]) < 0.2
        assert rot_err_deg(gt, est.pose) < 0.1
    else:
        assert est.reason


def test_sequence_continues_through_a_lost_frame(seq):
    vo = svo.StereoOdometry(seq.rig, P)
    black = np.zeros_like(seq.left[0])
    frames = [(seq.left[0], seq.right[0]), (seq.left[1], seq.right[1]), (black, black),
              (seq.left[3], seq.right[3]), (seq.left[4], seq.right[4])]
    results = [vo.process(l, r) for l, r in frames]
    assert results[0] is None
    assert [e.status for e in results[1:]] == ["ok", "lost", "lost", "ok"]
    assert vo.statuses == ["ok", "ok", "lost", "lost", "ok"]
    traj = vo.trajectory
    assert traj.shape == (5, 4, 4) and np.all(np.isfinite(traj))
    # After re-initialising on frame 3, the frame 3 -> 4 motion is right again.
    gt = rel(seq.poses[3], seq.poses[4])
    assert np.linalg.norm(rel(traj[3], traj[4])[:3, 3] - gt[:3, 3]) < 0.02


def test_determinism_across_runs_and_threads(seq):
    outs = []
    for threads in (1, 2, 0, 1):
        p = svo.Params()
        p.threads = threads
        vo = svo.StereoOdometry(seq.rig, p)
        for l, r in zip(seq.left[:4], seq.right[:4]):
            vo.process(l, r)
        outs.append(vo.trajectory)
    for o in outs[1:]:
        assert np.array_equal(o, outs[0]), "trajectories must be bit-identical"


BAD_IMAGES = [
    ("float image", lambda g: g.astype(np.float32), TypeError, "uint8"),
    ("int64 image", lambda g: g.astype(np.int64), TypeError, "uint8"),
    ("bool image", lambda g: g > 0, TypeError, "uint8"),
    ("list", lambda g: g.tolist(), TypeError, "numpy"),
    ("None", lambda g: None, TypeError, "uint8"),
    ("1-D", lambda g: g.ravel(), ValueError, "shape"),
    ("4-D", lambda g: g[None, :, :, None], ValueError, "shape"),
    ("2 channels", lambda g: np.stack([g, g], axis=2), ValueError, "shape"),
    ("empty", lambda g: g[:0], ValueError, "shape"),
    ("cropped", lambda g: g[:, :-1], ValueError, "calibration says"),
    ("transposed", lambda g: g.T.copy(), ValueError, "calibration says"),
    ("tiny", lambda g: g[:5, :5], ValueError, "calibration says"),
]


@pytest.mark.parametrize("name,make,exc,msg", BAD_IMAGES, ids=[b[0] for b in BAD_IMAGES])
@pytest.mark.parametrize("slot", range(4))
def test_bad_images_raise(seq, name, make, exc, msg, slot):
    imgs = [seq.left[0], seq.right[0], seq.left[1], seq.right[1]]
    imgs[slot] = make(imgs[slot])
    with pytest.raises(exc, match=msg):
        svo.estimate_pose(*imgs, seq.rig, P)


def test_non_contiguous_input_is_accepted(seq):
    # A strided view is copied, a C-contiguous array read in place: the same pixels, the
    # same result to the last bit.
    big = np.zeros((seq.left[0].shape[0], seq.left[0].shape[1] * 2), np.uint8)
    big[:, ::2] = seq.left[1]
    est = svo.estimate_pose(seq.left[0], seq.right[0], big[:, ::2], seq.right[1], seq.rig, P)
    assert est.ok
    ref = svo.estimate_pose(seq.left[0], seq.right[0], seq.left[1], seq.right[1], seq.rig, P)
    assert np.array_equal(est.pose, ref.pose)
    # Fortran order is contiguous too, column by column: read in logical order, not in place
    # (read in place it was transposed, and the frame failed).
    fortran = [np.asfortranarray(a) for a in (seq.left[0], seq.right[0], seq.left[1], seq.right[1])]
    assert np.array_equal(svo.estimate_pose(*fortran, seq.rig, P).pose, ref.pose)
    rgb = np.asfortranarray(np.repeat(seq.left[1][:, :, None], 3, axis=2))
    est = svo.estimate_pose(seq.left[0], seq.right[0], rgb, seq.right[1], seq.rig, P)
    assert np.array_equal(est.pose, ref.pose)


def test_input_arrays_are_read_in_place_and_left_as_they_were(seq):
    imgs = [np.ascontiguousarray(a) for a in (seq.left[0], seq.right[0], seq.left[1], seq.right[1])]
    before = [a.copy() for a in imgs]
    vo = svo.StereoOdometry(seq.rig, P)
    vo.process(imgs[0], imgs[1])
    assert vo.process(imgs[2], imgs[3]).ok
    assert svo.estimate_pose(*imgs, seq.rig, P).ok
    for a, b in zip(imgs, before):
        assert np.array_equal(a, b)
        # The read-only borrow ends with the call: the caller can reuse its buffers.
        assert a.flags.writeable
        a[0, 0] ^= 1


K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
BAD_CALIB = [
    ("f<=0", lambda: svo.Camera(np.diag([-1.0, 500.0, 1.0]), 640, 480), ValueError, "focal"),
    ("nan K", lambda: svo.Camera(np.full((3, 3), np.nan), 640, 480), ValueError, "non-finite"),
    ("skew", lambda: svo.Camera(np.array([[500.0, 3, 320], [0, 500, 240], [0, 0, 1]]), 640, 480), ValueError, "skew"),
    ("K 2x2", lambda: svo.Camera(np.eye(2), 640, 480), ValueError, "3x3"),
    ("K text", lambda: svo.Camera("K", 640, 480), TypeError, "3x3"),
    ("size 0", lambda: svo.Camera(K, 0, 480), ValueError, "too small"),
    ("negative size", lambda: svo.Camera(K, -5, 480), OverflowError, "negative"),
    ("pixel 0", lambda: svo.Camera.from_physical(0.85, 0.0, 1e-3, 640, 480), ValueError, "pixel size"),
    ("zero baseline", lambda: svo.StereoRig.rectified(K, 0.0, 640, 480), ValueError, "baseline"),
    ("nan baseline", lambda: svo.StereoRig.rectified(K, float("nan"), 640, 480), ValueError, "baseline"),
    ("negative baseline", lambda: svo.StereoRig.rectified(K, -0.1, 640, 480), ValueError, "baseline"),
    ("scaled R", lambda: svo.StereoRig(svo.Camera(K, 640, 480), svo.Camera(K, 640, 480), np.diag([2.0, 1, 1, 1])), ValueError, "orthonormal"),
    ("reflection", lambda: svo.StereoRig(svo.Camera(K, 640, 480), svo.Camera(K, 640, 480), np.diag([-1.0, 1, 1, 1])), ValueError, "reflection"),
    ("T 3x4", lambda: svo.StereoRig(svo.Camera(K, 640, 480), svo.Camera(K, 640, 480), np.eye(4)[:3]), ValueError, "4x4"),
    ("T zero baseline", lambda: svo.StereoRig(svo.Camera(K, 640, 480), svo.Camera(K, 640, 480), np.eye(4)), ValueError, "baseline"),
    ("T bad last row", lambda: svo.StereoRig(svo.Camera(K, 640, 480), svo.Camera(K, 640, 480), np.ones((4, 4))), ValueError, "last row"),
    ("sizes differ", lambda: svo.StereoRig(svo.Camera(K, 640, 480), svo.Camera(K, 320, 240), np.eye(4) - np.diag([0, 0, 0, 0])), ValueError, "baseline|differ"),
    ("unknown format", lambda: svo.StereoRig.from_file(__file__, format="xml"), ValueError, "unknown calibration format"),
    ("missing file", lambda: svo.StereoRig.from_file("/nonexistent.yaml"), OSError, "nonexistent"),
    ("kitti without size", lambda: svo.StereoRig.from_file(__file__, format="kitti"), ValueError, "image_size"),
]


@pytest.mark.parametrize("name,make,exc,msg", BAD_CALIB, ids=[b[0] for b in BAD_CALIB])
def test_bad_calibration_raises(name, make, exc, msg):
    with pytest.raises(exc, match=msg):
        make()


def test_bad_params_and_quest_inputs(seq):
    for section, field, value, msg in [
        ("stereo", "max_disparity", 0, "max_disparity"),
        ("stereo", "radius", 0, "radius"),
        ("harris", "k", 0.5, "harris.k"),
        ("harris", "max_corners", 0, "max_corners"),
        ("motion", "min_inliers", 2, "min_inliers"),
        ("motion", "inlier_threshold", -1.0, "inlier_threshold"),
        ("temporal", "min_score", 2.0, "min_score"),
        ("lk", "radius", 0, "lk.radius"),
        ("temporal", "new_per_bucket", 0, "temporal.new_per_bucket"),
        ("temporal", "track_max_shift", float("nan"), "temporal.track_max_shift"),
        ("temporal", "search_radius", 0, "temporal.search_radius"),
        ("harris", "buckets", 0, "harris.buckets"),
        ("scene", "min_depth_baselines", 0.0, "scene.min_depth_baselines"),
        ("scene", "max_flow", 1.5, "scene.max_flow"),
        ("scene", "predicted_flow", float("nan"), "scene.predicted_flow"),
        ("check", "history", 1, "check.history"),
        ("check", "min_inlier_fraction", -0.1, "check.min_inlier_fraction"),
        ("check", "prediction_gate", 0.0, "check.prediction_gate"),
    ]:
        p = svo.Params()
        setattr(getattr(p, section), field, value)
        with pytest.raises(ValueError, match=msg):
            svo.StereoOdometry(seq.rig, p)
    # Collinear vectors are valid input but leave the rotation undetermined.
    with pytest.raises(svo.EstimationError, match="collinear"):
        svo.quest([[1, 0, 0], [2, 0, 0]], [[1, 0, 0], [2, 0, 0]])
    with pytest.raises(ValueError):
        svo.quest([[1, 0, 0]], [[1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="N, 3"):
        svo.quest([[1, 0]], [[1, 0]])
    with pytest.raises(ValueError, match="finite"):
        svo.quest([[np.nan, 0, 0], [0, 1, 0]], [[1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="weights"):
        svo.quest([[1, 0, 0], [0, 1, 0]], [[1, 0, 0], [0, 1, 0]], weights=[1.0, -1.0])
    with pytest.raises(ValueError, match="format"):
        svo.StereoOdometry(seq.rig, P).save_trajectory("/tmp/x.txt", format="csv")
    with pytest.raises(ValueError, match="ground truth has"):
        svo.evaluate(np.stack([np.eye(4)] * 3), np.stack([np.eye(4)] * 2))


def test_kitti_calibration_with_images_of_another_size(tmp_path):
    # KITTI's two unlabelled P lines (1226x370); calib.txt records no size, so the principal
    # point (601.9, 183.1) is what tells images of another size.
    calib = tmp_path / "calib.txt"
    calib.write_text(
        "7.070912e+02 0 6.018873e+02 0 0 7.070912e+02 1.831104e+02 0 0 0 1 0\n"
        "7.070912e+02 0 6.018873e+02 -3.798145e+02 0 7.070912e+02 1.831104e+02 0 0 0 1 0\n"
    )
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        svo.StereoRig.from_file(str(calib), format="kitti", image_size=(1226, 370))
    with pytest.warns(UserWarning, match="613x185"):
        svo.StereoRig.from_file(str(calib), format="kitti", image_size=(613, 185))
    with pytest.raises(ValueError, match="outside the 306x92 image"):
        svo.StereoRig.from_file(str(calib), format="kitti", image_size=(306, 92))
