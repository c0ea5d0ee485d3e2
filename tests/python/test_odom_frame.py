"""The numbers of the ROS node's `odom` messages (`_ros.OdomFrame`, `io::odom` in Rust) against
the formulas written out here with numpy: the base's pose `T_bs T_s T_bs⁻¹`, its covariance
moved by the adjoint of the mount and rotated into the odometry frame's axes, the twist of a
step, and the chained covariance. Needs no ROS."""

import numpy as np
import pytest
from stereovo_rs._stereovo_rs import _ros


def rodrigues(w):
    a = np.linalg.norm(w)
    k = skew(np.asarray(w) / a) if a > 0 else np.zeros((3, 3))
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def quat_matrix(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def pose(rotvec, t):
    m = np.eye(4)
    m[:3, :3] = rodrigues(rotvec)
    m[:3, 3] = t
    return m


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def adjoint(t):
    a = np.zeros((6, 6))
    a[:3, :3] = a[3:, 3:] = t[:3, :3]
    a[:3, 3:] = skew(t[:3, 3]) @ t[:3, :3]
    return a


def spd(rng):
    a = rng.normal(size=(6, 6))
    return a @ a.T + np.eye(6) * 0.1


# A camera looking along the base's x, 1.2 up and 0.3 ahead, a little rolled.
MOUNT = pose([-1.2, 1.2, -1.2], [0.3, -0.05, 1.2])


def test_pose_covariance_and_twist_follow_the_mount():
    rng = np.random.default_rng(5)
    odom = _ros.OdomFrame(MOUNT)
    inv_mount = np.linalg.inv(MOUNT)
    for _ in range(20):
        t_s = pose(rng.normal(size=3) * 0.5, rng.normal(size=3) * 10)
        s, c = spd(rng), spd(rng) * 1e-3
        rel = pose(rng.normal(size=3) * 0.05, rng.normal(size=3))
        xyz, xyzw, cov, tw = odom.fields(t_s, s, (rel, c, 0.1))
        t_b = MOUNT @ t_s @ inv_mount
        assert np.allclose(xyz, t_b[:3, 3], atol=1e-12)
        assert xyzw[3] >= 0.0
        assert np.allclose(quat_matrix(xyzw), t_b[:3, :3], atol=1e-12)
        rot = np.zeros((6, 6))
        rot[:3, :3] = rot[3:, 3:] = t_b[:3, :3]
        want = rot @ adjoint(MOUNT) @ s @ adjoint(MOUNT).T @ rot.T
        assert np.allclose(cov.reshape(6, 6), want, rtol=1e-12, atol=1e-12)
        lin, ang, tcov = tw
        rel_b = MOUNT @ rel @ inv_mount
        assert np.allclose(lin, rel_b[:3, 3] / 0.1, atol=1e-12)
        assert np.allclose(rodrigues(np.asarray(ang) * 0.1), rel_b[:3, :3], atol=1e-12)
        assert np.allclose(tcov.reshape(6, 6), adjoint(MOUNT) @ c @ adjoint(MOUNT).T / 0.01, rtol=1e-12)
        g, f = rng.normal(size=(6, 7)) * 1e-2, rng.normal(size=(6, 7)) * 1e-3
        s2, g2 = odom.chain(rel, s, g, c, f)
        a = adjoint(np.linalg.inv(rel))
        assert np.allclose(s2, a @ s @ a.T + c, rtol=1e-12, atol=1e-12)
        assert np.allclose(g2, a @ g + f, rtol=1e-12, atol=1e-15)
        # Without a factor the systematic sum is only moved along.
        assert np.allclose(odom.chain(rel, s, g, c)[1], a @ g, rtol=1e-12, atol=1e-15)


def test_an_unmeasured_frame_inherits_its_steps_uncertainty():
    odom = _ros.OdomFrame(np.eye(4))
    prev = np.eye(6) * 0.5
    rel = pose([0.0, 0.1, 0.0], [0.0, 0.0, 2.0])
    want = prev + np.diag(np.maximum(np.array([0.0, 0.0, 2.0, 0.0, 0.1, 0.0]) ** 2, 1e-6) * 100.0)
    g = np.arange(42.0).reshape(6, 7) * 1e-3
    s2, g2 = odom.unmeasured(prev, g, rel)
    assert np.allclose(s2, want, rtol=1e-12)
    a = adjoint(np.linalg.inv(rel))
    assert np.allclose(g2, a @ g, rtol=1e-12)
    s3, g3 = odom.unmeasured(prev, g)
    assert np.allclose(s3, prev + np.eye(6) * 1e-4, rtol=1e-12)
    assert np.array_equal(g3, g)


def test_no_step_or_no_time_means_no_twist():
    odom = _ros.OdomFrame(np.eye(4))
    assert odom.fields(np.eye(4), np.eye(6))[3] is None
    assert odom.fields(np.eye(4), np.eye(6), (np.eye(4), np.eye(6), 0.0))[3] is None


def test_bad_input_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="base_to_sensor"):
        _ros.OdomFrame(np.diag([1.0, 2.0, 1.0, 1.0]))
    odom = _ros.OdomFrame(np.eye(4))
    with pytest.raises(ValueError, match="cov must be 6x6"):
        odom.fields(np.eye(4), np.eye(5))
    with pytest.raises(ValueError, match="t_sensor"):
        odom.fields(np.full((4, 4), np.nan), np.eye(6))


def test_the_odometry_bytes_are_what_rclpy_serialises():
    serialization = pytest.importorskip("rclpy.serialization", reason="rclpy not installed: pip install 'stereovo-rs[ros2]'")
    from nav_msgs.msg import Odometry

    rng = np.random.default_rng(9)
    odom = _ros.OdomFrame(MOUNT)
    t_s, s, c = pose(rng.normal(size=3), rng.normal(size=3)), spd(rng), spd(rng) * 1e-3
    rel = pose(rng.normal(size=3) * 0.05, rng.normal(size=3))
    for step in [(rel, c, 0.1), None]:
        stamp = 1_700_000_000_123_456_789
        data, xyz, xyzw = odom.message(stamp, "odom", "base_link", t_s, s, step)
        pos, q, cov, tw = odom.fields(t_s, s, step)
        assert list(xyz) == list(pos) and list(xyzw) == list(q)
        m = Odometry()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        m.header.frame_id, m.child_frame_id = "odom", "base_link"
        p = m.pose.pose
        p.position.x, p.position.y, p.position.z = pos
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
        m.pose.covariance = cov
        if tw is None:
            m.twist.covariance = (np.eye(6) * 1e6).ravel()
        else:
            lin, ang, m.twist.covariance = tw
            m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.linear.z = lin
            m.twist.twist.angular.x, m.twist.twist.angular.y, m.twist.twist.angular.z = ang
        # Byte for byte what rclpy would send for the same message.
        assert data == serialization.serialize_message(m)
        back = serialization.deserialize_message(data, Odometry)
        assert back.child_frame_id == "base_link" and back.header.stamp.nanosec == 123_456_789
