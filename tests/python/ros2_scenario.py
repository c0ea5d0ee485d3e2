"""One ROS 2 scenario, run inside a network namespace of its own (see test_ros2.py): starts the
`stereovo` node as a process, plays stereo frames to it as Image + CameraInfo, records what it
publishes, and writes a JSON report.

    python ros2_scenario.py CONFIG.json OUT.json

CONFIG: frames ("demo" | "kitti" | "bag": the images of `bag`, with the CameraInfo fields
`infos`), n, mode ("lockstep": each pair waits for its status; or
"rate": played at rate_hz), node_args (after --ros-args), ns (the node's namespace, for the
topic names), bad (bad messages sent after frame `bad_at`), reset_at (call ~/reset after that
frame), sigint (stop the node with SIGINT at the end), reference (compute the Python API's
poses on the same frames, with the rig from the same CameraInfo), fake_tf (give the node a
stand-in tf2_ros that publishes its transforms on `tf_fake`).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict

import numpy as np
import rclpy
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import String
from std_srvs.srv import Trigger

import stereovo_rs as sv
from stereovo_rs._stereovo_rs import _ros

sys.path.insert(0, str(Path(__file__).parent))
from bags import camera_info_fields  # noqa: E402


FAKE_TF2_ROS = """
from geometry_msgs.msg import TransformStamped


class TransformBroadcaster:
    def __init__(self, node, qos=100):
        self.pub = node.create_publisher(TransformStamped, "tf_fake", qos)

    def sendTransform(self, transform):
        for t in transform if isinstance(transform, list) else [transform]:
            self.pub.publish(t)
"""


def load_frames(cfg):
    """(left images, right images, CameraInfo left/right, rectified)."""
    n = cfg["n"]
    if cfg["frames"] == "demo":
        seq = sv.synth.demo_sequence(n)
        fields = camera_info_fields(seq.rig)
        infos = []
        for w, h, K, R, P in fields:
            m = CameraInfo()
            m.width, m.height, m.distortion_model = w, h, "plumb_bob"
            m.d = [0.0] * 5
            m.k, m.r, m.p = [float(v) for v in K.ravel()], [float(v) for v in R.ravel()], [float(v) for v in P.ravel()]
            infos.append(m)
        return list(seq.left), list(seq.right), infos, False
    if cfg["frames"] == "bag":
        # A bag of bags.write_bag, its CameraInfos given as bags.camera_infos writes them.
        infos = []
        for f in cfg["infos"]:
            m = CameraInfo()
            m.width, m.height, m.distortion_model = f["width"], f["height"], "plumb_bob"
            m.d, m.k, m.r, m.p = f["d"], f["k"], f["r"], f["p"]
            infos.append(m)
        pairs = [(l, r) for k, (l, r, _) in zip(range(n), sv.open_recording(cfg["bag"]))]
        return [l for l, _ in pairs], [r for _, r in pairs], infos, False
    rec = sv.open_recording(cfg["kitti_dir"])
    rig = rec.rig
    K = np.asarray(rig.left.K)
    infos = []
    for i in range(2):
        m = CameraInfo()
        m.width, m.height, m.distortion_model = rig.left.width, rig.left.height, "plumb_bob"
        m.d = [0.0] * 5
        P = np.zeros((3, 4))
        P[:, :3] = K
        P[0, 3] = -K[0, 0] * rig.baseline if i == 1 else 0.0
        m.k, m.r, m.p = [float(v) for v in K.ravel()], [float(v) for v in np.eye(3).ravel()], [float(v) for v in P.ravel()]
        infos.append(m)
    ls, rs = [], []
    for k, (l, r, _) in enumerate(rec):
        if k >= n:
            break
        ls.append(l)
        rs.append(r)
    return ls, rs, infos, True


def image_msg(img, stamp_ns, frame_id, encoding="mono8"):
    m = Image()
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    m.header.frame_id = frame_id
    m.height, m.width = img.shape
    m.encoding, m.is_bigendian, m.step = encoding, 0, img.shape[1]
    m.data = np.ascontiguousarray(img).tobytes()
    return m


def main():
    cfg = json.loads(Path(sys.argv[1]).read_text())
    out_path = Path(sys.argv[2])
    lefts, rights, infos, rectified = load_frames(cfg)
    ns = cfg.get("ns", "")
    t = lambda name: f"{ns}/{name}" if ns else name  # noqa: E731
    node_log = open(out_path.with_suffix(".node.log"), "w")
    # Lockstep scenarios lose no frame: 1.4 MB images over best-effort UDP do get lost.
    node_args = list(cfg.get("node_args", [])) + ["-p", f"reliability:={cfg.get('reliability', 'reliable')}"]
    if rectified:
        node_args += ["-p", "rectified:=true"]
    cmd = [sys.executable, "-m", "stereovo_rs.ros2", *cfg.get("cli_args", []), "--ros-args", *node_args]
    env = dict(os.environ)
    if cfg.get("fake_tf"):
        # tf2_ros is not on PyPI: a stand-in with its TransformBroadcaster's interface
        # publishes each transform the node sends on `tf_fake`.
        fake = out_path.parent / "fake_tf"
        (fake / "tf2_ros").mkdir(parents=True, exist_ok=True)
        (fake / "tf2_ros" / "__init__.py").write_text(FAKE_TF2_ROS)
        env["PYTHONPATH"] = os.pathsep.join([str(fake), env.get("PYTHONPATH", "")])
    node = subprocess.Popen(cmd, stdout=node_log, stderr=subprocess.STDOUT, env=env)

    rclpy.init()
    player = Node("player")
    topics = cfg.get("topics", {})
    pubs = {
        "li": player.create_publisher(Image, topics.get("left", t("left/image_raw")), 10),
        "ri": player.create_publisher(Image, topics.get("right", t("right/image_raw")), 10),
        "lc": player.create_publisher(CameraInfo, t("left/camera_info"), 10),
        "rc": player.create_publisher(CameraInfo, t("right/camera_info"), 10),
    }
    odoms, statuses = [], []
    player.create_subscription(Odometry, t("odom"), lambda m: odoms.append((time.monotonic(), m)), 100)
    player.create_subscription(String, t("status"), lambda m: statuses.append((time.monotonic(), json.loads(m.data))), 100)
    tfs = []
    if cfg.get("fake_tf"):
        player.create_subscription(TransformStamped, t("tf_fake"), tfs.append, 100)
    reset = player.create_client(Trigger, t("stereovo/reset"))

    def spin(seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            rclpy.spin_once(player, timeout_sec=0.01)

    # Discovery: every publisher matched by the node, and the node's outputs matched by us.
    spin(20.0, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
    ready = all(p.get_subscription_count() > 0 for p in pubs.values())
    t0 = 1_700_000_000_000_000_000
    period = 100_000_000
    sent = []
    info_frame = "cam_left_optical"
    li_msg, ri_msg = infos
    li_msg.header.frame_id, ri_msg.header.frame_id = info_frame, "cam_right_optical"
    reset_resp = None
    for i, (l, r) in enumerate(zip(lefts, rights)):
        stamp = t0 + i * period
        for m in (li_msg, ri_msg):
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        if cfg.get("info_change_at") == i:
            li_msg.k = [v * (1.01 if k == 0 else 1.0) for k, v in enumerate(li_msg.k)]
        pubs["lc"].publish(li_msg)
        pubs["rc"].publish(ri_msg)
        if cfg.get("info_change_at") == i:
            # The changed CameraInfo must reach the node before this frame's images. A sample
            # lost on the way (1.4 MB images overflow the receive buffer) is only sent again
            # after the writer's next heartbeat, seconds later, and a reliable reader delivers
            # in order; so wait until the node has acknowledged every CameraInfo sent.
            for p in (pubs["lc"], pubs["rc"]):
                p.wait_for_all_acked(Duration(seconds=10.0))
        spin(0.02 if i == 0 else 0.0)
        pubs["li"].publish(image_msg(l, stamp, info_frame))
        pubs["ri"].publish(image_msg(r, stamp, "cam_right_optical"))
        sent.append((stamp, time.monotonic()))
        if cfg["mode"] == "lockstep":
            spin(10.0, lambda: any(s.get("stamp") == stamp * 1e-9 for _, s in statuses))
        else:
            spin(1.0 / cfg["rate_hz"])
        if cfg.get("bad_at") == i:
            bad = cfg.get("bad", [])
            for k, kind in enumerate(bad):
                bs = stamp + period * (k + 1) // (len(bad) + 1)
                if kind == "encoding":
                    pubs["li"].publish(image_msg(l, bs, info_frame, encoding="yuv422"))
                    pubs["ri"].publish(image_msg(r, bs, "cam_right_optical"))
                elif kind == "size":
                    pubs["li"].publish(image_msg(l[:-8], bs, info_frame))
                    pubs["ri"].publish(image_msg(r[:-8], bs, "cam_right_optical"))
                elif kind == "backwards":
                    pubs["li"].publish(image_msg(l, stamp - 3 * period, info_frame))
                # The node reports each bad message on `status`; wait for it (a slow host would
                # otherwise let the next pair replace this one in the node's queue of one).
                spin(10.0, lambda: sum(s.get("status") == "bad" for _, s in statuses) > k)
        if cfg.get("reset_at") == i:
            reset.wait_for_service(timeout_sec=5.0)
            fut = reset.call_async(Trigger.Request())
            spin(5.0, lambda: fut.done())
            reset_resp = fut.result().message if fut.done() else None
    spin(3.0, lambda: len(statuses) >= len(sent) and cfg["mode"] == "lockstep")
    spin(1.0)

    exit_s = None
    if cfg.get("sigint", True):
        t_int = time.monotonic()
        node.send_signal(signal.SIGINT)
        try:
            node.wait(timeout=10.0)
            exit_s = time.monotonic() - t_int
        except subprocess.TimeoutExpired:
            node.kill()
    else:
        node.kill()
    node.wait()
    node_log.close()

    reference = None
    if cfg.get("reference"):
        rig = _ros.rig_from_camera_info(serialize_message(infos[0]), serialize_message(infos[1]), rectified)
        vo = sv.StereoOdometry(rig, sv.Params())
        streamed = []
        # The pose covariance odom should carry (base_to_sensor identity): each ok frame's
        # covariance and systematic factor chained onto its reference's, as docs/ros2.md says.
        frame = _ros.OdomFrame(np.eye(4))
        chain: Dict[int, Any] = {}
        covs = []
        for i, (l, r) in enumerate(zip(lefts, rights)):
            est = vo.process(l, r)
            streamed.append(vo.pose(-1).reshape(16).tolist())
            if est is None:
                chain[i] = (np.zeros((6, 6)), np.zeros((6, 7)))
            elif est.ok and est.covariance is not None:
                ref = est.reference_frame
                rel = np.linalg.inv(vo.pose(ref)) @ vo.pose(i)
                chain[i] = frame.chain(rel, *chain[ref], est.covariance, est.systematic_factor)
            else:
                continue
            s_, g_ = chain[i]
            covs.append(list(frame.fields(vo.pose(i), s_ + g_ @ g_.T)[2]))
        # `streamed`: each frame's pose as `process` returned it (what odom carries); `poses`:
        # the trajectory at the end, refined by the window (what save_trajectory writes).
        reference = {"poses": vo.trajectory.reshape(-1, 16).tolist(), "streamed": streamed,
                     "statuses": vo.statuses, "covs": covs}
    rels = []
    for _, m in odoms:
        p, q = m.pose.pose.position, m.pose.pose.orientation
        rels.append(
            {
                "stamp_ns": m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                "frame_id": m.header.frame_id,
                "child_frame_id": m.child_frame_id,
                "xyz": [p.x, p.y, p.z],
                "xyzw": [q.x, q.y, q.z, q.w],
                "cov": list(m.pose.covariance),
                "twist_cov": list(m.twist.covariance),
            }
        )
    tf_report = [
        {
            "stamp_ns": m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
            "frame_id": m.header.frame_id,
            "child_frame_id": m.child_frame_id,
            "xyz": [m.transform.translation.x, m.transform.translation.y, m.transform.translation.z],
            "xyzw": [m.transform.rotation.x, m.transform.rotation.y, m.transform.rotation.z, m.transform.rotation.w],
        }
        for m in tfs
    ]
    sent_at = dict(sent)
    latencies = [1e3 * (ta - sent_at[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec])
                 for ta, m in odoms if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec in sent_at]
    report = {
        "ready": ready,
        "sent": [s for s, _ in sent],
        "odom": rels,
        "tf": tf_report,
        "statuses": [s for _, s in statuses],
        "latency_ms": latencies,
        "exit_s": exit_s,
        "returncode": node.returncode,
        "reset": reset_resp,
        "reference": reference,
        "log": Path(out_path.with_suffix(".node.log")).read_text(),
    }
    out_path.write_text(json.dumps(report))
    player.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
