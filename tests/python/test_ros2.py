"""The ROS 2 node (`stereovo_rs.ros2`), fed by a player process, each scenario inside a network
namespace of its own with loopback only (`unshare -n`, `ip link set lo up`), discovery limited
to localhost and a ROS_DOMAIN_ID of its own: nothing a test sends leaves the machine. Skips
when rclpy (the `[ros2]` extra) is missing or `unshare -n` is not allowed; `scripts/test.sh`
installs the extra and runs them as root."""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import kitti_dir

HERE = Path(__file__).parent

try:
    import rclpy  # noqa: F401

    HAVE_RCLPY = True
except ImportError:
    HAVE_RCLPY = False


def _netns_ok():
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (util-linux, iproute2) is not installed"
    r = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True, text=True)
    return None if r.returncode == 0 else f"`unshare -n` is not allowed here ({r.stderr.strip()})"


NETNS_WHY = _netns_ok()
pytestmark = [
    pytest.mark.skipif(not HAVE_RCLPY, reason="rclpy not installed: pip install 'stereovo-rs[ros2]'"),
    pytest.mark.skipif(NETNS_WHY is not None, reason=f"ROS tests need a network namespace: {NETNS_WHY}"),
]

_domain = [40]


def run_scenario(tmp_path, **cfg):
    """Runs ros2_scenario.py with `cfg` in a fresh network namespace; returns its report."""
    cfg.setdefault("mode", "lockstep")
    cfg.setdefault("frames", "demo")
    cfg.setdefault("n", 8)
    _domain[0] += 1
    c, out = tmp_path / "cfg.json", tmp_path / "out.json"
    c.write_text(json.dumps(cfg))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(_domain[0]),
               RCUTILS_COLORIZED_OUTPUT="0", PYTHONUNBUFFERED="1")
    inner = f"ip link set lo up && exec {sys.executable} {HERE / 'ros2_scenario.py'} {c} {out}"
    r = subprocess.run(["unshare", "-n", "sh", "-c", inner], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and out.exists(), f"scenario failed:\n{r.stdout}\n{r.stderr}"
    rep = json.loads(out.read_text())
    assert rep["ready"], f"the node's topics were never matched:\n{rep['log']}"
    return rep


def odom_matrices(rep):
    from stereovo_rs.ros2 import pose_from_xyzquat

    return [pose_from_xyzquat(o["xyz"] + o["xyzw"]) for o in rep["odom"]]


def test_the_node_publishes_the_python_apis_poses_with_their_stamps(tmp_path):
    rep = run_scenario(tmp_path, n=10, reference=True, node_args=["-p", "save_trajectory:=" + str(tmp_path / "t.txt")])
    ref = [np.array(p).reshape(4, 4) for p in rep["reference"]["poses"]]
    streamed = [np.array(p).reshape(4, 4) for p in rep["reference"]["streamed"]]
    got = odom_matrices(rep)
    assert len(got) == len(ref) == len(streamed) == 10, rep["log"]
    assert [o["stamp_ns"] for o in rep["odom"]] == rep["sent"]
    # odom carries each frame's pose as it was estimated; the quaternion round trip costs
    # ~1e-16; 1e-9 is the bar.
    for a, b in zip(got, streamed):
        assert np.abs(a - b).max() < 1e-9
    assert all(o["frame_id"] == "odom" and o["child_frame_id"] == "base_link" for o in rep["odom"])
    # The accumulated covariance grows and stays symmetric positive definite after the first.
    traces = [np.trace(np.array(o["cov"]).reshape(6, 6)) for o in rep["odom"]]
    assert traces[0] == 0.0 and all(b > a for a, b in zip(traces[1:], traces[2:]))
    for o in rep["odom"][1:]:
        c = np.array(o["cov"]).reshape(6, 6)
        assert np.allclose(c, c.T) and np.linalg.eigvalsh(c).min() > 0
    # It is the Python API's per-frame covariances and systematic factors, chained (the
    # scenario chains them itself): the same numbers to rounding.
    want = rep["reference"]["covs"]
    assert len(want) == len(rep["odom"])
    for o, w in zip(rep["odom"], want):
        assert np.allclose(o["cov"], w, rtol=1e-9, atol=1e-18)
    # SIGINT ends it within a second and the trajectory is written.
    assert rep["exit_s"] is not None and rep["exit_s"] < 1.0, rep["log"]
    assert rep["returncode"] == 0
    # The saved trajectory is the refined one (the sliding window moves frames still in it).
    saved = np.loadtxt(tmp_path / "t.txt").reshape(-1, 3, 4)
    assert len(saved) == 10 and np.abs(saved - np.array(ref)[:, :3, :]).max() < 1e-8
    st = rep["statuses"]
    assert st[-1]["status"] == "ok" and st[-1]["processed"] == 10 and st[-1]["dropped"] == 0
    # The self-calibration's estimate rides along; the rig fits its images, so no rows' correction.
    cal = st[-1]["calibration"]
    assert cal["frames_used"] > 0 and "disparity_offset_px" in cal and cal["rows"] is None, cal


def test_the_node_matches_stereovo_run_on_kitti_frames(tmp_path):
    d = kitti_dir()
    n = 8
    saved = tmp_path / "node.txt"
    rep = run_scenario(tmp_path, frames="kitti", kitti_dir=str(d), n=n, reference=True,
                       node_args=["-p", "save_trajectory:=" + str(saved)])
    # odom: each frame's pose as the Python API's process returned it on the same pairs, with
    # the images' stamps.
    streamed = [np.array(p).reshape(4, 4) for p in rep["reference"]["streamed"]]
    assert [o["stamp_ns"] for o in rep["odom"]] == rep["sent"]
    assert len(streamed) == n and all(np.abs(a - b).max() < 1e-9 for a, b in zip(odom_matrices(rep), streamed))
    out = tmp_path / "run.txt"
    subprocess.run([str(Path(sys.executable).parent / "stereovo"), "run", str(d), "--max-frames", str(n), "--out", str(out)], check=True, capture_output=True)
    ref = np.loadtxt(out).reshape(-1, 3, 4)
    assert len(rep["odom"]) == n, rep["log"]
    # Both files hold the refined trajectory; KITTI writes 10 significant digits.
    got = np.loadtxt(saved).reshape(-1, 3, 4)
    assert got.shape == ref.shape and np.abs(got - ref).max() < 1e-8


def test_played_faster_than_it_runs_pairs_are_dropped_not_queued(tmp_path):
    rep = run_scenario(tmp_path, mode="rate", rate_hz=200.0, n=40)
    st = rep["statuses"]
    assert st, rep["log"]
    last = st[-1]
    assert last["dropped"] > 0, last
    assert last["processed"] + last["dropped"] <= 40
    assert last["processed"] < 40
    # Never more than one pair waits: each processed pair was the newest one completed when its
    # processing began (queue_size 1), so no pose is more than the pair in hand stale.
    frames = [s for s in st if "process_ms" in s]
    assert frames and all(s["behind"] == 0 for s in frames), [s["behind"] for s in frames]
    # Memory stays flat: a queue that kept the dropped pairs would grow by 2.8 MB a pair (the
    # demo's 1392x1040 images), 100 MB over this run. Measured, 100 pairs in lockstep: the
    # node's peak RSS grows from 120 to 137 MB over the first 50 frames (the window filling,
    # the allocator's pools) and stays there over the next 50.
    rss = [s["peak_rss_mb"] for s in frames]
    assert rss[-1] - rss[0] < 30.0, rss


def test_remapping_namespace_and_parameter_file(tmp_path):
    pf = tmp_path / "p.yaml"
    pf.write_text("/front/stereovo:\n  ros__parameters:\n    odom_frame_id: world\n    base_frame_id: rover\n")
    rep = run_scenario(
        tmp_path,
        n=4,
        ns="/front",
        topics={"left": "/cam0/image_raw"},
        node_args=["-r", "__ns:=/front", "-r", "left/image_raw:=/cam0/image_raw", "--params-file", str(pf)],
    )
    assert len(rep["odom"]) == 4, rep["log"]
    assert rep["odom"][0]["frame_id"] == "world" and rep["odom"][0]["child_frame_id"] == "rover"


def test_bad_messages_are_logged_and_the_node_goes_on(tmp_path):
    rep = run_scenario(tmp_path, n=8, bad_at=3, bad=["encoding", "size", "backwards"])
    log = rep["log"]
    assert "yuv422" in log and "not supported" in log, log
    assert "image, but the calibration is for" in log or "differ in size" in log, log
    assert "is not after the previous one" in log, log
    assert len(rep["odom"]) == 8, log
    assert rep["statuses"][-1]["status"] == "ok"


def test_reset_restarts_from_identity(tmp_path):
    rep = run_scenario(tmp_path, n=8, reset_at=4)
    assert rep["reset"] and "identity" in rep["reset"]
    got = odom_matrices(rep)
    # Frames 0-4 before the reset, 5-7 after: frame 5 is the new origin.
    assert len(got) == 8, rep["log"]
    assert np.abs(got[5] - np.eye(4)).max() < 1e-12
    assert np.abs(got[4][:3, 3]).max() > 0


def test_a_changed_camera_info_reinitialises(tmp_path):
    rep = run_scenario(tmp_path, n=8, info_change_at=4)
    frames = [s.get("frame") for s in rep["statuses"]]
    assert "the CameraInfo changed" in rep["log"], (frames, rep["log"])
    assert len(rep["odom"]) == 8, (frames, rep["log"])
    # The new estimator starts from the pair sent with the new CameraInfo (or, if the executor
    # ran that pair's image callbacks first, the next one), continuing from the last pose.
    assert frames[:4] == [0, 1, 2, 3] and 0 in frames[4:6], frames


def test_raw_distorted_camera_info_gives_stereovo_runs_trajectory(tmp_path):
    from bags import RADTAN, camera_infos, distorted_walk, write_bag

    n = 8
    seq = distorted_walk(n, tmp_path)
    bag = tmp_path / "walk.bag"
    write_bag(bag, seq, "ros1", distortion=RADTAN)
    stereovo = str(Path(sys.executable).parent / "stereovo")
    out = tmp_path / "run.txt"
    subprocess.run([stereovo, "run", str(bag), "--out", str(out)], check=True, capture_output=True)
    ref = np.loadtxt(out).reshape(-1, 3, 4)
    saved = tmp_path / "node.txt"
    rep = run_scenario(tmp_path, frames="bag", bag=str(bag), infos=camera_infos(seq.rig, RADTAN), n=n,
                       node_args=["-p", "save_trajectory:=" + str(saved)])
    assert len(rep["odom"]) == n, rep["log"]
    assert "raw (rectified by warping)" in rep["log"], rep["log"]
    got = np.loadtxt(saved).reshape(-1, 3, 4)
    assert got.shape == ref.shape and np.abs(got - ref).max() < 1e-8
    # The lenses are undone: against the rendered path the error is a fraction of what it is
    # when the CameraInfo leaves them out. Measured: 0.017 cm with the lenses, 0.117 cm
    # without (7x), over 21 cm.
    flat = tmp_path / "flat.bag"
    write_bag(flat, seq, "ros1")
    subprocess.run([stereovo, "run", str(flat), "--out", str(tmp_path / "flat.txt")], check=True, capture_output=True)
    truth = np.asarray(seq.poses)[:, :3, 3]
    err = np.linalg.norm(got[:, :, 3] - truth, axis=1).max()
    err_flat = np.linalg.norm(np.loadtxt(tmp_path / "flat.txt").reshape(-1, 3, 4)[:, :, 3] - truth, axis=1).max()
    print(f"largest position error over {n} frames: {err:.4f} cm with the lenses, {err_flat:.4f} cm without")
    assert err < 0.05 and err_flat > 4 * err, (err, err_flat)


def test_tf_carries_the_odom_pose(tmp_path):
    # With a stand-in tf2_ros (the real one is not on PyPI): every odom message has its
    # transform odom -> base_link, with the same stamp and pose, the camera mounted on the
    # base as an optical frame (z forward, x right) 10 cm ahead and 20 cm up.
    rep = run_scenario(tmp_path, n=5, fake_tf=True,
                       node_args=["-p", "base_to_sensor:=[0.1,0.0,0.2,-0.5,0.5,-0.5,0.5]"])
    assert "TF is off" not in rep["log"], rep["log"]
    assert len(rep["tf"]) == len(rep["odom"]) == 5, rep["log"]
    for t, o in zip(rep["tf"], rep["odom"]):
        assert (t["stamp_ns"], t["frame_id"], t["child_frame_id"]) == (o["stamp_ns"], "odom", "base_link")
        assert np.abs(np.array(t["xyz"] + t["xyzw"]) - np.array(o["xyz"] + o["xyzw"])).max() < 1e-12
    # The base moves forward (its x) as the camera moves along its z.
    assert rep["tf"][-1]["xyz"][0] > 0.0
