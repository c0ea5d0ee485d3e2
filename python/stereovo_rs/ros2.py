"""The ROS 2 node: stereo image topics in, odometry out.

Start it with ``stereovo ros2 [--params my.toml] [--ros-args ...]`` or
``python -m stereovo_rs.ros2``; it is named ``stereovo``. It needs ``rclpy`` and the message
packages: ``pip install 'stereovo-rs[ros2]'``, or a sourced ROS 2 install.

Subscriptions (relative names, as ``stereo_image_proc``; sensor-data QoS, best effort, unless
``reliability:=reliable``):
``left/image_raw``, ``right/image_raw`` (``sensor_msgs/Image``, or with ``compressed:=true``
``left/image_raw/compressed``, ``right/image_raw/compressed``), ``left/camera_info``,
``right/camera_info``. Images arrive as CDR bytes and are decoded by the bag reader's decoders,
so a live stream and a recorded bag give the same pixels. Left and right pair by header stamp
(within ``max_stamp_diff``, default half the left frame period).

Publications: ``odom`` (``nav_msgs/Odometry``), ``pose`` (``geometry_msgs/PoseStamped``),
``path`` (``nav_msgs/Path``), ``status`` (``std_msgs/String``, JSON: the frame's status and
timing, and under ``calibration`` the self-calibration's estimate) and, where ``tf2_ros``
can be imported, TF ``odom_frame_id`` -> ``base_frame_id``. Service ``~/reset``
(``std_srvs/Trigger``).

A frame that is not ``ok`` publishes no pose: its ``status`` says why, and the next ``ok``
frame's covariance carries the uncertainty of the frames in between (see ``docs/ros2.md``).

Pose covariance. A frame's estimate has the covariance C of xi, T_true = T_ref^-1 T_cur exp(xi)
(right perturbation, translation first), against its reference frame, and the factor F of the
calibration's systematic errors (``systematic_factor``), which are the same in every frame.
Chained, S_cur = Ad(T_rel^-1) S_ref Ad(T_rel^-1)^T + C and G_cur = Ad(T_rel^-1) G_ref + F,
with S = 0 and G = 0 at the first frame; the pose covariance is S + G G^T. ``odom``
carries it moved to the base frame (Ad of ``base_to_sensor``) and rotated into the odometry
axes (a right perturbation's position error is R rho, its rotation error R phi). The twist is
the motion against the reference frame over the time between them, with covariance C / dt^2 in
the base frame.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Deque, Dict, List, Optional, Tuple

import numpy as np

from . import Params, RowCorrection, StereoOdometry, StereoRig, StereoVOError, save_trajectory
from ._stereovo_rs import _ros  # type: ignore[attr-defined]

try:
    import rclpy
    from geometry_msgs.msg import PoseStamped, TransformStamped
    from nav_msgs.msg import Odometry, Path as PathMsg
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
except ImportError as e:  # pragma: no cover - depends on the install
    raise ImportError(
        f"the ROS 2 node needs rclpy and the ROS message packages ({e.name} is missing): "
        "pip install 'stereovo-rs[ros2]', or source a ROS 2 install"
    ) from e

Mat = np.ndarray
# How long an image callback waits for the idle worker to take the pair it completed (it
# takes tens of microseconds; the bound only matters if the worker thread cannot run).
HAND_OVER_TIMEOUT_S = 0.005


def _peak_rss_mb() -> Optional[float]:
    """The process's peak resident memory (MB), from /proc (Linux; None elsewhere).

    Not ``getrusage``: Linux carries its ``ru_maxrss`` over ``exec``, so a node started by a
    big process would report its parent's peak."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"VmHWM:"):
                    return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        pass
    return None


def _inv(t: Mat) -> Mat:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def pose_from_xyzquat(v: List[float]) -> Mat:
    """4x4 of [x, y, z, qx, qy, qz, qw]."""
    if len(v) != 7:
        raise ValueError(f"base_to_sensor needs 7 numbers [x, y, z, qx, qy, qz, qw], got {len(v)}")
    x, y, z, w = v[3], v[4], v[5], v[6]
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0:
        raise ValueError("base_to_sensor: the quaternion is zero")
    x, y, z, w = x / n, y / n, z / n, w / n
    t = np.eye(4)
    t[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    t[:3, 3] = v[:3]
    return t


def _calib_fields(m: Any) -> Tuple[Any, ...]:
    """What of a CameraInfo defines the calibration (not its header)."""
    return (m.width, m.height, m.distortion_model, tuple(m.d), tuple(m.k), tuple(m.r), tuple(m.p))


# The chain state (independent, systematic) of the odometry's origin: exactly known.
_ORIGIN_CHAIN: Tuple[Mat, Mat] = (np.zeros((6, 6)), np.zeros((6, 7)))



def _rows_status(rows: Optional[RowCorrection]) -> Optional[Dict[str, Any]]:
    """The rows' correction of the first pair as JSON (a sigma not fitted is null)."""
    if rows is None:
        return None

    def fin(v: float) -> Optional[float]:
        return v if math.isfinite(v) else None

    return {
        "pitch_deg": rows.pitch_deg,
        "pitch_sigma_deg": fin(rows.pitch_sigma_deg),
        "yaw_from_rows_deg": rows.yaw_from_rows_deg,
        "yaw_from_rows_sigma_deg": fin(rows.yaw_from_rows_sigma_deg),
        "roll_deg": rows.roll_deg,
        "roll_sigma_deg": fin(rows.roll_sigma_deg),
        "cy_px": rows.cy_px,
        "cy_sigma_px": fin(rows.cy_sigma_px),
        "rectified": rows.rectified,
        "rows_before_px": rows.rows_before_px,
        "rows_after_px": rows.rows_after_px,
    }

class Segment:
    """The odometry since the last (re)start: its estimator, where it starts in ``odom``, and
    per frame the image stamp and the chain state of its covariance: (independent 6x6,
    systematic 6x7), the pose covariance being S + G G^T."""

    def __init__(self, vo: StereoOdometry, origin: Mat) -> None:
        self.vo = vo
        self.origin = origin
        self.stamps: List[int] = []
        self.cov: Dict[int, Tuple[Mat, Mat]] = {}


class StereoNode(Node):  # type: ignore[misc]
    """The ``stereovo`` node (see the module's docstring)."""

    def __init__(self, params_file: Optional[str] = None, **kwargs: Any) -> None:
        super().__init__("stereovo", **kwargs)
        d = self.declare_parameter
        d("params", params_file or "")
        d("calib", "")
        d("compressed", False)
        d("rectified", False)
        d("max_stamp_diff", 0.0)
        d("queue_size", 1)
        d("path_max_len", 1000)
        d("odom_frame_id", "odom")
        d("base_frame_id", "base_link")
        d("sensor_frame_id", "")
        d("base_to_sensor", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        d("save_trajectory", "")
        d("trajectory_format", "kitti")
        d("threads", 0)
        d("publish_tf", True)
        d("reliability", "best_effort")
        g = lambda n: self.get_parameter(n).value  # noqa: E731

        pf = g("params")
        self.vo_params = Params.from_file(pf) if pf else Params()
        if g("threads"):
            self.vo_params.threads = int(g("threads"))
        self.vo_params.validate()
        self.calib_file: str = g("calib")
        self.compressed: bool = bool(g("compressed"))
        self.rectified: bool = bool(g("rectified"))
        self.queue_size = max(1, int(g("queue_size")))
        self.path_max_len = max(1, int(g("path_max_len")))
        self.odom_frame: str = g("odom_frame_id")
        self.base_frame: str = g("base_frame_id")
        self.sensor_frame: str = g("sensor_frame_id")
        # The pose, covariance and twist of `odom` in the base's frame (`io::odom`).
        self.odom = _ros.OdomFrame(pose_from_xyzquat(list(g("base_to_sensor"))))
        self.save_path: str = g("save_trajectory")
        self.save_format: str = g("trajectory_format")
        if self.save_format not in ("kitti", "tum"):
            raise ValueError(f"trajectory_format must be 'kitti' or 'tum', got {self.save_format!r}")
        msd = float(g("max_stamp_diff"))
        self.pairer = _ros.StampPairer(msd if msd > 0.0 else None, 8)

        self.lock = threading.Condition()
        self.msgs: Dict[int, bytes] = {}
        self.next_id = 0
        # (stamp, left, right, arrival, the pair's number among the pairs completed)
        self.pending: Deque[Tuple[int, bytes, bytes, float, int]] = deque()
        # Set by the worker once it has taken a pair it was waiting for (see `_on_image`).
        self.worker_idle = False
        self.taken = threading.Event()
        self.stopping = False
        self.warned_info = False
        self.counts = {"pairs": 0, "dropped": 0, "unpaired": 0, "bad": 0, "processed": 0}
        self.info: Dict[str, Any] = {"left": None, "right": None}
        self.info_fields: Dict[str, Any] = {"left": None, "right": None}
        self.rig: Optional[StereoRig] = None
        self.rig_fields: Optional[Tuple[Any, Any]] = None
        self.segments: List[Segment] = []
        self.path: Deque[PoseStamped] = deque(maxlen=self.path_max_len)
        self.last_pose = np.eye(4)

        img_type = CompressedImage if self.compressed else Image
        suffix = "/compressed" if self.compressed else ""
        self.topics = {s: f"{s}/image_raw{suffix}" for s in ("left", "right")}
        rel = g("reliability")
        if rel not in ("best_effort", "reliable"):
            raise ValueError(f"reliability must be 'best_effort' or 'reliable', got {rel!r}")
        qos = qos_profile_sensor_data
        if rel == "reliable":
            # A reliable publisher (a bag being played, a test) then loses no frame; a camera
            # driver's best-effort publisher does not connect to a reliable subscription.
            qos = QoSProfile(depth=qos.depth, history=qos.history, reliability=ReliabilityPolicy.RELIABLE)
        for side in ("left", "right"):
            self.create_subscription(
                img_type, self.topics[side], lambda m, s=side: self._on_image(s, m), qos, raw=True
            )
            self.create_subscription(
                CameraInfo, f"{side}/camera_info", lambda m, s=side: self._on_info(s, m), qos
            )
        self.pub_odom = self.create_publisher(Odometry, "odom", 10)
        self.pub_pose = self.create_publisher(PoseStamped, "pose", 10)
        self.pub_path = self.create_publisher(PathMsg, "path", 1)
        self.pub_status = self.create_publisher(String, "status", 10)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.tf = None
        if bool(g("publish_tf")):
            try:
                from tf2_ros import TransformBroadcaster  # type: ignore[import-not-found]

                self.tf = TransformBroadcaster(self)
            except ImportError:
                self.get_logger().info(
                    "tf2_ros cannot be imported (it is not among the pip packages): TF is off; "
                    "odom and pose are published (source a ROS 2 install for TF)"
                )
        self.worker = threading.Thread(target=self._work, name="stereovo-worker", daemon=True)
        self.worker.start()
        self.get_logger().info(
            f"listening on {self.resolve_topic_name(self.topics['left'])} and "
            f"{self.resolve_topic_name(self.topics['right'])}"
        )

    # --- the executor's callbacks: short, never blocking on a frame ---------------------

    def _on_info(self, side: str, m: Any) -> None:
        # Compared here, as it arrives (drivers send one with every image), rather than on
        # the worker between an image's arrival and its odom.
        fields = _calib_fields(m)
        with self.lock:
            self.info[side] = m
            self.info_fields[side] = fields
            self.lock.notify()

    def _on_image(self, side: str, data: bytes) -> None:
        arrival = time.monotonic()
        try:
            stamp = _ros.header_stamp(data)
        except Exception as e:  # noqa: BLE001 - a bad message is logged, not raised
            self._bad(self.topics[side], f"cannot read its header ({e}); is it a {'CompressedImage' if self.compressed else 'Image'}?")
            return
        with self.lock:
            mid = self.next_id
            self.next_id += 1
            self.msgs[mid] = data
            pair, dropped, out_of_order = self.pairer.push(side, stamp, mid)
            for d in dropped:
                self.msgs.pop(d, None)
            if out_of_order:
                self.counts["bad"] += 1
            else:
                self.counts["unpaired"] += len(dropped)
            hand_over = False
            if pair is not None:
                _, lid, rid = pair
                l, r = self.msgs.pop(lid), self.msgs.pop(rid)
                self.counts["pairs"] += 1
                self.pending.append((stamp, l, r, arrival, self.counts["pairs"]))
                while len(self.pending) > self.queue_size:
                    self.pending.popleft()
                    self.counts["dropped"] += 1
                hand_over = self.worker_idle and not self._info_missing()
                if hand_over:
                    self.taken.clear()
                self.lock.notify()
        if hand_over:
            # The idle worker needs the GIL to start, and this thread would otherwise keep it
            # for the executor's next wait set (about half a millisecond of Python): wait,
            # with the GIL released, until the worker has the pair (tens of microseconds).
            # The bound keeps the executor going should the worker not wake.
            self.taken.wait(HAND_OVER_TIMEOUT_S)
        if out_of_order:
            msg = (
                f"{self.resolve_topic_name(self.topics[side])}: stamp {stamp * 1e-9:.6f} s is not "
                "after the previous one (a bag played in a loop, or a clock reset?); the message "
                "is not used; call ~/reset to start again"
            )
            self.get_logger().error(msg)
            with self.lock:
                counts = dict(self.counts)
            self.pub_status.publish(String(data=json.dumps({"status": "bad", "reason": msg, **counts})))

    def _bad(self, what: str, why: str) -> None:
        with self.lock:
            self.counts["bad"] += 1
            counts = dict(self.counts)
        msg = f"{what}: {why}; the message is not used"
        self.get_logger().error(msg)
        self.pub_status.publish(String(data=json.dumps({"status": "bad", "reason": msg, **counts})))

    def _on_reset(self, _req: Any, resp: Any) -> Any:
        with self.lock:
            self.segments.clear()
            self.path.clear()
            self.last_pose = np.eye(4)
            for d in self.pairer.clear():
                self.msgs.pop(d, None)
        resp.success = True
        resp.message = "odometry restarted from identity at the next pair"
        self.get_logger().info(resp.message)
        return resp

    # --- the worker: one pair at a time, with the GIL released while it is processed -----

    def _work(self) -> None:
        while True:
            with self.lock:
                # Without a calibration file a pair waits (replaced by newer ones) until both
                # CameraInfos have come: they often arrive just after the first images.
                while not self.stopping and (not self.pending or self._info_missing()):
                    if self.pending and not self.warned_info:
                        self.warned_info = True
                        self.get_logger().warning(
                            f"waiting for CameraInfo on {self._info_missing()}; publish it, or "
                            "give the calibration with -p calib:=FILE"
                        )
                    self.worker_idle = True
                    self.lock.wait()
                self.worker_idle = False
                if self.stopping:
                    return
                stamp, l, r, arrival, number = self.pending.popleft()
                behind = self.counts["pairs"] - number
            self.taken.set()
            try:
                self._frame(stamp, l, r, arrival, behind)
            except Exception as e:  # noqa: BLE001 - the node keeps running
                self.get_logger().error(f"frame at {stamp * 1e-9:.6f} s: {e}")

    def _info_missing(self) -> str:
        """The CameraInfo topics not heard yet, when the calibration comes from them."""
        if self.calib_file:
            return ""
        return " and ".join(
            self.resolve_topic_name(f"{s}/camera_info") for s in ("left", "right") if self.info[s] is None
        )

    def _decode(self, side: str, data: bytes) -> Optional[Mat]:
        try:
            _, img = _ros.decode_image(data, self.compressed)
            return img  # type: ignore[no-any-return]
        except Exception as e:  # noqa: BLE001
            self._bad(self.resolve_topic_name(self.topics[side]), str(e))
            return None

    def _ensure_rig(self, size: Tuple[int, int]) -> bool:
        """The rig for images of `size` (w, h); re-initialises when the CameraInfo changed."""
        with self.lock:
            li, ri = self.info["left"], self.info["right"]
            fields = (self.info_fields["left"], self.info_fields["right"])
        if self.calib_file:
            if self.rig is None:
                self.rig = StereoRig.from_file(self.calib_file, image_size=size)
                self._log_rig(f"from {self.calib_file}")
            return True
        if li is None or ri is None:  # the worker waits for both; a reset may clear nothing
            return False
        if self.rig is not None and fields == self.rig_fields:
            return True
        rig = _ros.rig_from_camera_info(serialize_message(li), serialize_message(ri), self.rectified)
        if not self.sensor_frame:
            self.sensor_frame = li.header.frame_id or "camera"
        if self.rig is not None:
            self.get_logger().error(
                "the CameraInfo changed: the odometry re-initialises with the new calibration, "
                "continuing from the last pose"
            )
            with self.lock:
                self.segments.append(Segment(StereoOdometry(rig, self.vo_params), self.last_pose.copy()))
        self.rig, self.rig_fields = rig, fields
        self._log_rig("from left/camera_info and right/camera_info")
        return True

    def _log_rig(self, where: str) -> None:
        rig = self.rig
        assert rig is not None
        self.get_logger().info(
            f"calibration {where}: {rig.left.width}x{rig.left.height}, fx {rig.left.fx:.2f}, "
            f"baseline {rig.baseline:.4f}, {'rectified' if rig.is_rectified else 'raw (rectified by warping)'}"
        )

    def _segment(self) -> Segment:
        with self.lock:
            if not self.segments:
                assert self.rig is not None
                self.segments.append(Segment(StereoOdometry(self.rig, self.vo_params), self.last_pose.copy()))
            return self.segments[-1]

    def _frame(self, stamp: int, l_data: bytes, r_data: bytes, arrival: float, behind: int) -> None:
        start = time.monotonic()
        left, right = self._decode("left", l_data), self._decode("right", r_data)
        decoded = time.monotonic()
        if left is None or right is None:
            return
        if left.shape != right.shape:
            self._bad("the pair", f"left {left.shape[1]}x{left.shape[0]} and right {right.shape[1]}x{right.shape[0]} differ in size")
            return
        size = (left.shape[1], left.shape[0])
        if not self._ensure_rig(size):
            return
        rig = self.rig
        assert rig is not None
        if (rig.left.width, rig.left.height) != size:
            self._bad(
                self.resolve_topic_name(self.topics["left"]),
                f"a {size[0]}x{size[1]} image, but the calibration is for "
                f"{rig.left.width}x{rig.left.height} (the CameraInfo of another camera or mode?)",
            )
            return
        seg = self._segment()
        first = len(seg.vo) == 0
        t0 = time.perf_counter()
        try:
            est = seg.vo.process(left, right)
        except (StereoVOError, ValueError) as e:
            self._bad("the pair", str(e))
            return
        ms = (time.perf_counter() - t0) * 1e3
        seg.stamps.append(stamp)
        i = len(seg.vo) - 1
        if first and seg.vo.calibration_health is not None:
            h = seg.vo.calibration_health
            (self.get_logger().warning if h.warning else self.get_logger().info)(f"calibration health: {h}")
        t_s = seg.origin @ seg.vo.pose(i)
        status: Dict[str, Any] = {
            "frame": i,
            "stamp": stamp * 1e-9,
            "wait_ms": round((start - arrival) * 1e3, 3),
            "decode_ms": round((decoded - start) * 1e3, 3),
            "process_ms": round(ms, 3),
            "behind": behind,
        }
        published = None
        if est is None:
            seg.cov[i] = _ORIGIN_CHAIN
            status.update(status="ok", reason="first frame: the origin")
            published = self._publish(stamp, t_s, seg.cov[i][0], None)
        else:
            status.update(
                status=est.status, failure=est.failure, reason=est.reason,
                matches=est.num_matches, inliers=est.num_inliers, reference_frame=est.reference_frame,
                repeated=est.repeated,
            )
            ref = est.reference_frame
            s_ref = seg.cov.get(ref)
            # The covariance is the measurement's against the reference frame; `est.pose` is
            # the step from the previous frame, which differs while a keyframe is kept.
            rel = _inv(seg.vo.pose(ref)) @ seg.vo.pose(i)
            if est.ok and est.covariance is not None and s_ref is not None:
                s, g = self.odom.chain(rel, s_ref[0], s_ref[1], est.covariance, est.systematic_factor)
                seg.cov[i] = (s, g)
                dt = (stamp - seg.stamps[ref]) * 1e-9 if ref < len(seg.stamps) else 0.0
                published = self._publish(stamp, t_s, s + g @ g.T, (rel, est.covariance, dt))
            else:
                # No pose is published; the next ok frame measures against a frame whose
                # covariance is known (the tracker re-initialises on a frame after a loss).
                prev = seg.cov.get(i - 1, _ORIGIN_CHAIN)
                seg.cov[i] = self.odom.unmeasured(prev[0], prev[1], rel if est.ok else None)
            for k in [k for k in seg.cov if k < i - 256]:
                del seg.cov[k]
        self.last_pose = t_s
        with self.lock:
            self.counts["processed"] += 1
            status.update(self.counts)
        # From the second image's arrival to the odom message (or to now, without one).
        status["latency_ms"] = round(((published or time.monotonic()) - arrival) * 1e3, 3)
        status["peak_rss_mb"] = _peak_rss_mb()
        cal = seg.vo.calibration_estimate
        if cal is not None:
            # The self-calibration: what it estimates and applies, and how sure.
            status["calibration"] = {
                "disparity_offset_px": cal.disparity_offset_px,
                "disparity_offset_sigma_px": cal.disparity_offset_sigma_px,
                "disparity_curvature_px": cal.disparity_curvature_px,
                "disparity_curvature_sigma_px": cal.disparity_curvature_sigma_px,
                "convergence_deg": cal.convergence_deg,
                "convergence_sigma_deg": cal.convergence_sigma_deg,
                "cx_error_px": cal.cx_error_px,
                "cx_error_sigma_px": cal.cx_error_sigma_px,
                "applied_px": cal.applied_px,
                "applied_curvature_px": cal.applied_curvature_px,
                "convergence_from_rows_deg": cal.convergence_from_rows_deg,
                "convergence_confirmed": cal.convergence_confirmed,
                "frames_used": cal.frames_used,
                "converged": cal.converged,
                "warning": cal.warning,
                "rows": _rows_status(cal.rows),
            }
        self.pub_status.publish(String(data=json.dumps(status)))

    def _publish(self, stamp: int, t_s: Mat, s: Mat, twist: Optional[Tuple[Mat, Mat, float]]) -> float:
        """Publishes odom, pose, TF and path; returns when odom went out (monotonic s)."""
        # The Odometry message is built in Rust as CDR bytes and published as they are:
        # building it field by field in Python took most of the node's own time.
        data, xyz, xyzw = self.odom.message(int(stamp), self.odom_frame, self.base_frame, t_s, s, twist)
        self.pub_odom.publish(data)
        sent = time.monotonic()
        ps = PoseStamped()
        ps.header.stamp.sec, ps.header.stamp.nanosec = divmod(int(stamp), 1_000_000_000)
        ps.header.frame_id = self.odom_frame
        p = ps.pose
        p.position.x, p.position.y, p.position.z = xyz
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = xyzw
        self.pub_pose.publish(ps)
        if self.tf is not None:
            tf = TransformStamped()
            tf.header = ps.header
            tf.child_frame_id = self.base_frame
            tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = (
                p.position.x, p.position.y, p.position.z)
            tf.transform.rotation = p.orientation
            self.tf.sendTransform(tf)
        with self.lock:
            self.path.append(ps)
            poses = list(self.path) if self.pub_path.get_subscription_count() > 0 else None
        if poses is not None:  # a long path costs milliseconds to convert: only when heard
            path = PathMsg()
            path.header = ps.header
            path.poses = poses
            self.pub_path.publish(path)
        return sent

    # --- shutdown ----------------------------------------------------------------------

    def stop(self) -> None:
        """Stops the worker (after the frame it is on) and writes `save_trajectory`."""
        with self.lock:
            self.stopping = True
            self.lock.notify_all()
        self.worker.join(timeout=5.0)
        if self.save_path:
            self.write_trajectory(self.save_path, self.save_format)

    def write_trajectory(self, path: str, fmt: str) -> int:
        """Writes every processed frame's pose in ``odom`` (the sensor's, chained over
        re-initialisations); returns the number of poses."""
        with self.lock:
            segs = list(self.segments)
        poses = [seg.origin @ seg.vo.pose(i) for seg in segs for i in range(len(seg.vo))]
        stamps = [t * 1e-9 for seg in segs for t in seg.stamps[: len(seg.vo)]]
        save_trajectory(path, np.array(poses).reshape(-1, 4, 4), fmt, stamps if fmt == "tum" else None)
        print(f"stereovo ros2: wrote {len(poses)} poses to {path}", file=sys.stderr)
        return len(poses)


def main(argv: Optional[List[str]] = None) -> int:
    """``stereovo ros2 [--params my.toml] [--ros-args ...]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    params_file = None
    ours = args[: args.index("--ros-args")] if "--ros-args" in args else args
    if "--params" in ours:
        k = args.index("--params")
        if k + 1 >= len(args):
            print("stereovo ros2: --params needs a TOML file", file=sys.stderr)
            return 2
        params_file = args[k + 1]
        del args[k : k + 2]
    if any(a in ("-h", "--help") for a in ours):
        print(__doc__)
        return 0
    rclpy.init(args=["stereovo", *args])
    node = None
    try:
        node = StereoNode(params_file=params_file)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, StereoVOError, OSError) as e:
        print(f"stereovo ros2: {e}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
