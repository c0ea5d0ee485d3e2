"""open_recording: an ASL folder written here (PGM images, cam1 missing one frame) reads as
stereo pairs with their times and rig, and runs through StereoOdometry like the arrays do."""

import numpy as np
import pytest

import stereovo_rs as svo

T0 = 1_403_715_273_262_142_976  # ns, as EuRoC stamps


def save_pgm(path, img):
    h, w = img.shape
    path.write_bytes(b"P5\n%d %d\n255\n" % (w, h) + np.ascontiguousarray(img, np.uint8).tobytes())


def write_asl(root, seq, drop_right):
    t_bs = {"cam0": np.eye(4), "cam1": np.linalg.inv(np.asarray(seq.rig.T_right_left))}
    for cam, imgs, c in (("cam0", seq.left, seq.rig.left), ("cam1", seq.right, seq.rig.right)):
        d = root / "mav0" / cam
        (d / "data").mkdir(parents=True)
        K = np.asarray(c.K)
        data = ", ".join(repr(float(v)) for v in t_bs[cam].ravel())
        (d / "sensor.yaml").write_text(
            "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n"
            f"  data: [{data}]\nrate_hz: 20\nresolution: [{c.width}, {c.height}]\n"
            f"camera_model: pinhole\nintrinsics: [{float(K[0, 0])!r}, {float(K[1, 1])!r}, {float(K[0, 2])!r}, {float(K[1, 2])!r}]\n"
            "distortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
        )
        rows = ["#timestamp [ns],filename"]
        for i, img in enumerate(imgs):
            if cam == "cam1" and i == drop_right:
                continue
            t = T0 + 50_000_000 * i
            save_pgm(d / "data" / f"{t}.pgm", img)
            rows.append(f"{t},{t}.pgm")
        (d / "data.csv").write_text("\n".join(rows) + "\n")


def test_open_recording_reads_pairs_times_and_rig(tmp_path):
    seq = svo.synth.demo_sequence(5)
    write_asl(tmp_path, seq, drop_right=3)
    rec = svo.open_recording(tmp_path)
    assert rec.kind == "asl" and len(rec) == 4 and rec.unpaired == [f"cam0: {T0 + 150_000_000}"]
    np.testing.assert_allclose(np.diff(rec.times), [0.05, 0.05, 0.1], atol=1e-6)
    np.testing.assert_allclose(rec.rig.T_right_left, seq.rig.T_right_left, atol=1e-12)
    left, right, t = rec[0]
    np.testing.assert_array_equal(left, seq.left[0])
    np.testing.assert_array_equal(right, seq.right[0])
    assert t == rec.times[0] and "pairs=4" in repr(rec)
    with pytest.raises(IndexError):
        rec[4]
    vo = svo.StereoOdometry(rec.rig)
    for left, right, _ in rec:
        vo.process(left, right)
    assert vo.statuses == ["ok"] * 4


def test_not_a_recording_says_what_it_expects(tmp_path):
    with pytest.raises(ValueError, match="mav0/cam0/data.csv"):
        svo.open_recording(tmp_path)
