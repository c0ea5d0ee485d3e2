"""ROS bags and MCAP as recordings: bags written here with `rosbags` (ROS 1, ROS 2 sqlite3,
ROS 2 MCAP, a bare .mcap) from the rendered demo sequence must give the same images, rig and
trajectory as the arrays they were written from, through `open_recording` and `stereovo run`;
bad bags get errors that name the file, topic or field."""

import numpy as np
import pytest

pytest.importorskip("rosbags")

import stereovo_rs as svo  # noqa: E402
from stereovo_rs._stereovo_rs import _cli_main  # noqa: E402

from bags import PERIOD_NS, T0_NS, write_bag  # noqa: E402

FRAMES = 5
KINDS = {"ros1": "rosbag1", "sqlite3": "rosbag2_sqlite3", "mcap": "rosbag2_mcap", "mcap_file": "mcap"}


@pytest.fixture(scope="module")
def seq():
    return svo.synth.demo_sequence(FRAMES)


@pytest.fixture(scope="module")
def reference(seq):
    """The trajectory of the arrays themselves, on the renderer's rig."""
    vo = svo.StereoOdometry(seq.rig)
    for left, right in zip(seq.left, seq.right):
        vo.process(left, right)
    assert vo.statuses == ["ok"] * FRAMES
    return np.asarray(vo.trajectory)


def bag_path(tmp_path, kind, name="rec"):
    return tmp_path / {"ros1": f"{name}.bag", "mcap_file": f"{name}.mcap"}.get(kind, name)


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_container_reads_like_the_arrays(tmp_path, seq, reference, kind):
    path = bag_path(tmp_path, kind)
    stamps = write_bag(path, seq, kind)
    rec = svo.open_recording(path)
    assert rec.kind == KINDS[kind] and len(rec) == FRAMES and rec.unpaired == []
    # The header stamps, in s.
    np.testing.assert_allclose(rec.times, np.asarray(stamps) * 1e-9, rtol=0, atol=1e-6)
    # K, D, R, P of the CameraInfo give back the rendered rig (to rounding: 2.2e-16 measured).
    np.testing.assert_allclose(rec.rig.T_right_left, seq.rig.T_right_left, atol=1e-12)
    np.testing.assert_allclose(rec.rig.left.K, seq.rig.left.K, atol=1e-12)
    for i, (left, right, t) in enumerate(rec):
        np.testing.assert_array_equal(left, seq.left[i])
        np.testing.assert_array_equal(right, seq.right[i])
        assert t == rec.times[i]
    left, right, _ = rec[-2]
    np.testing.assert_array_equal(right, seq.right[FRAMES - 2])
    vo = svo.StereoOdometry(rec.rig)
    for left, right, _ in rec:
        vo.process(left, right)
    # Same images, a rig equal to 1e-16: the same trajectory (measured identical; 1e-9 allows
    # the last bit of the rig to move a pose).
    np.testing.assert_allclose(np.asarray(vo.trajectory), reference, atol=1e-9)


@pytest.mark.parametrize("kind", ["ros1", "mcap_file"])
def test_stereovo_run_on_a_bag_writes_the_same_trajectory_with_header_stamps(tmp_path, seq, reference, kind):
    path = bag_path(tmp_path, kind)
    stamps = write_bag(path, seq, kind)
    out = tmp_path / "est.txt"
    assert _cli_main(["stereovo", "run", str(path), "--out", str(out), "-q"]) == 0
    np.testing.assert_allclose(svo.load_trajectory(out), reference, atol=1e-9)
    tum = tmp_path / "est.tum"
    assert _cli_main(["stereovo", "run", str(path), "--out", str(tum), "--format", "tum", "-q"]) == 0
    t = np.loadtxt(tum)[:, 0]
    np.testing.assert_allclose(t, np.asarray(stamps) * 1e-9, rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "encoding,compressed",
    [("mono16", None), ("rgb8", None), ("bgr8", None), ("bgra8", None), ("mono8", "png")],
)
def test_image_encodings_decode_to_the_same_grey(tmp_path, seq, encoding, compressed):
    path = tmp_path / "enc.bag"
    topics = ("/cam0/image_raw", "/cam1/image_raw")
    if compressed:
        topics = tuple(t + "/compressed" for t in topics)
    write_bag(path, seq, "ros1", encoding=encoding, compressed=compressed, topics=topics)
    rec = svo.open_recording(path)
    left, right, _ = rec[1]
    np.testing.assert_array_equal(left, seq.left[1])
    np.testing.assert_array_equal(right, seq.right[1])


def test_jpeg_compressed_images_track(tmp_path, seq):
    path = tmp_path / "jpeg.mcap"
    write_bag(path, seq, "mcap_file", compressed="jpeg",
              topics=("/left/image_raw/compressed", "/right/image_raw/compressed"))
    rec = svo.open_recording(path)
    left, _, _ = rec[0]
    # JPEG at quality 95 is lossy: within a few grey levels on average.
    assert np.abs(left.astype(int) - seq.left[0]).mean() < 3
    vo = svo.StereoOdometry(rec.rig)
    for left, right, _ in rec:
        vo.process(left, right)
    assert vo.statuses == ["ok"] * FRAMES


def test_unpaired_and_late_messages_pair_by_stamp(tmp_path, seq):
    path = tmp_path / "gap.bag"
    # The right camera 3 ms late (pairs: half a 50 ms period allowed) and missing frame 2.
    write_bag(path, seq, "ros1", drop_right=2, right_lag_ns=3_000_000)
    rec = svo.open_recording(path)
    assert len(rec) == FRAMES - 1
    assert rec.unpaired == [f"/stereo/left/image_raw: {T0_NS + 2 * PERIOD_NS}"]
    # A tolerance under the lag pairs nothing, and says so.
    with pytest.raises(svo.BagError, match="max-stamp-diff"):
        svo.open_recording(path, max_stamp_diff=0.001)


def test_topics_given_found_or_listed(tmp_path, seq):
    path = tmp_path / "two.bag"
    write_bag(path, seq, "ros1", topics=("/rig/cam0/image_raw", "/rig/cam1/image_raw"),
              extra_topics=("/chatter",))
    assert len(svo.open_recording(path, left_topic="/rig/cam0/image_raw")) == FRAMES
    with pytest.raises(svo.BagError, match=r"/nope.*no such image topic.*/rig/cam0/image_raw \(sensor_msgs/Image, 5 messages\)"):
        svo.open_recording(path, left_topic="/nope")
    # Swapped topics are refused by the rig itself: P[0,3] of the "right" camera is 0.
    with pytest.raises(svo.BagError, match="swapped"):
        svo.open_recording(path, left_topic="/rig/cam1/image_raw", right_topic="/rig/cam0/image_raw")
    out = tmp_path / "o.txt"
    assert _cli_main(["stereovo", "run", str(path), "--left-topic", "/rig/cam0/image_raw",
                      "--out", str(out), "-q"]) == 0


def test_no_camera_info_asks_for_calib_and_calib_replaces_it(tmp_path, seq, reference):
    path = tmp_path / "nocal.bag"
    write_bag(path, seq, "ros1", camera_info=False)
    with pytest.raises(svo.BagError, match=r"no CameraInfo.*/stereo/left/camera_info.*--calib"):
        svo.open_recording(path)
    rig = tmp_path / "rig.toml"
    rig.write_text(seq.rig.to_toml())
    rec = svo.open_recording(path, calib=rig)
    np.testing.assert_allclose(rec.rig.T_right_left, seq.rig.T_right_left, atol=1e-12)
    out = tmp_path / "o.txt"
    assert _cli_main(["stereovo", "run", str(path), "--calib", str(rig), "--out", str(out), "-q"]) == 0
    np.testing.assert_allclose(svo.load_trajectory(out), reference, atol=1e-9)


def test_unsupported_encoding_names_it(tmp_path, seq):
    path = tmp_path / "yuv.bag"
    write_bag(path, seq, "ros1", encoding="yuv422")
    rec = svo.open_recording(path)
    with pytest.raises(svo.BagError, match=r"/stereo/left/image_raw.*`yuv422` is not supported.*mono8"):
        rec[0]
    # stereovo run reports the frames as unreadable and goes on (exit 0, every frame skipped).
    out = tmp_path / "o.txt"
    assert _cli_main(["stereovo", "run", str(path), "--out", str(out), "-q"]) == 0
    assert len(svo.load_trajectory(out)) == FRAMES


@pytest.mark.parametrize("kind", ["ros1", "mcap_file", "sqlite3"])
def test_a_truncated_bag_is_an_error_naming_it(tmp_path, seq, kind):
    path = bag_path(tmp_path, kind)
    write_bag(path, seq, kind)
    f = path / "rec.db3" if kind == "sqlite3" else path
    if kind == "sqlite3":
        (f,) = path.glob("*.db3")
    data = f.read_bytes()
    f.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(svo.BagError, match=str(path.name)):
        svo.open_recording(path)
