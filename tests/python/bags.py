"""Writes rendered stereo sequences as ROS bags with the `rosbags` package (a ROS 1 `.bag`, a
ROS 2 bag folder with sqlite3 or MCAP storage, or a bare `.mcap` file): `sensor_msgs/Image`
(or `CompressedImage`) on two topics plus their `CameraInfo`, stamped 50 ms apart."""

import io
import shutil
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 50_000_000


def camera_info_fields(rig):
    """K, R, P of each camera as ROS's stereo calibration writes them: R turns the raw camera
    into the common rectified one, the right P has P[0,3] = -fx * baseline. With x_r = Rlr x_l
    + t and rect_l = rect_r + (B, 0, 0): R_right's first row is -t/|t|, R_left = R_right Rlr."""
    T = np.asarray(rig.T_right_left, dtype=np.float64)
    rot, t = T[:3, :3], T[:3, 3]
    b = float(np.linalg.norm(t))
    x = -t / b
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    r_right = np.vstack([x, y, np.cross(x, y)])
    r_left = r_right @ rot
    out = []
    for i, (c, R) in enumerate(((rig.left, r_left), (rig.right, r_right))):
        K = np.asarray(c.K, dtype=np.float64)
        P = np.zeros((3, 4))
        P[:, :3] = np.asarray(rig.left.K)
        P[0, 3] = -P[0, 0] * b if i == 1 else 0.0
        out.append((c.width, c.height, K, R, P))
    return out


def _image_msg(store, img, encoding, header, compressed):
    ts = store.types
    if compressed == "png":
        buf = io.BytesIO()
        _pil().fromarray(img).save(buf, format="PNG")
        return ts["sensor_msgs/msg/CompressedImage"](
            header=header, format="mono8; png compressed ", data=np.frombuffer(buf.getvalue(), np.uint8)
        )
    if compressed == "jpeg":
        buf = io.BytesIO()
        _pil().fromarray(img).save(buf, format="JPEG", quality=95)
        return ts["sensor_msgs/msg/CompressedImage"](
            header=header, format="jpeg", data=np.frombuffer(buf.getvalue(), np.uint8)
        )
    if encoding == "mono8":
        data, step = img, img.shape[1]
    elif encoding == "mono16":
        data = (img.astype(np.uint16) * 257).astype("<u2").view(np.uint8)
        step = 2 * img.shape[1]
    elif encoding in ("rgb8", "bgr8"):
        data, step = np.repeat(img[:, :, None], 3, axis=2), 3 * img.shape[1]
    elif encoding in ("rgba8", "bgra8"):
        a = np.full(img.shape + (1,), 255, np.uint8)
        data, step = np.concatenate([np.repeat(img[:, :, None], 3, axis=2), a], axis=2), 4 * img.shape[1]
    else:
        data, step = img, img.shape[1]  # any other label: one byte a pixel
    return ts["sensor_msgs/msg/Image"](
        header=header,
        height=img.shape[0],
        width=img.shape[1],
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=np.ascontiguousarray(data).reshape(-1).view(np.uint8),
    )


def _pil():
    from PIL import Image as PILImage

    return PILImage


# The radial-tangential lenses of `distorted_walk` (plumb_bob: k1, k2, p1, p2, k3), the
# left one as strong as a wide-angle machine-vision lens, the right one a little weaker.
RADTAN = ([-0.12, 0.03, 4e-4, -3e-4, 0.0], [-0.1, 0.02, -2e-4, 5e-4, 0.0])


def distorted_walk(frames, tmp_dir):
    """The paper's scene through two 640x480 cameras with the lenses of RADTAN (principal
    points off centre, focal lengths 0.7 % apart, 20 cm apart; units cm), the rover walking
    3 cm a frame while turning 0.3 degrees: a raw pair as a camera driver publishes it."""
    import stereovo_rs as sv

    def cam(f, d):
        return (f"width = 640\nheight = 480\nK = [[{f}, 0, 321.5], [0, {f}, 238.0], [0, 0, 1]]\n"
                f"distortion = {{ model = \"radtan\", coeffs = {d} }}\n")

    toml = tmp_dir / "radtan_rig.toml"
    toml.write_text("T_right_left = [[1, 0, 0, -20], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
                    f"[left]\n{cam(600.0, RADTAN[0])}[right]\n{cam(604.0, RADTAN[1])}")
    rig = sv.StereoRig.from_file(toml)
    poses = []
    for i in range(frames):
        a = np.radians(0.3 * i)
        m = np.eye(4)
        m[:3, :3] = [[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]]
        m[2, 3] = 3.0 * i
        poses.append(m)
    return sv.synth.render_paper_scene(np.array(poses), rig=rig)


def camera_infos(rig, distortion=None):
    """Per camera, the CameraInfo fields `write_bag` writes (width, height, d, k, r, p as
    lists), with `distortion` (a plumb_bob D per camera) or none."""
    out = []
    for cam, (width, height, K, R, P) in enumerate(camera_info_fields(rig)):
        d = list(distortion[cam]) if distortion is not None else [0.0] * 5
        out.append({"width": width, "height": height, "d": d, "k": K.ravel().tolist(),
                    "r": R.ravel().tolist(), "p": P.ravel().tolist()})
    return out


def write_bag(
    path,
    seq,
    kind,
    *,
    distortion=None,
    topics=("/stereo/left/image_raw", "/stereo/right/image_raw"),
    encoding="mono8",
    compressed=None,
    camera_info=True,
    drop_right=None,
    right_lag_ns=0,
    extra_topics=(),
):
    """Writes `seq` (a `stereovo_rs.synth` sequence) to `path` as `kind`: "ros1", "sqlite3",
    "mcap" (a ROS 2 folder with MCAP storage) or "mcap_file" (that folder's lone .mcap file,
    moved to `path`), the CameraInfos with `distortion` (see `camera_infos`). Returns the
    header stamps of the left images (ns)."""
    path = Path(path)
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ts = store.types
    img_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    info_type = "sensor_msgs/msg/CameraInfo"
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        writer = Writer1(path)
    else:
        folder = path.with_suffix("") if kind == "mcap_file" else path
        plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
        writer = Writer2(folder, version=8, storage_plugin=plugin)
    stamps = []
    with writer as w:
        img_conns = [w.add_connection(t, img_type, typestore=store) for t in topics]
        info_conns = []
        if camera_info:
            for t in topics:
                base = t[: -len("/compressed")] if t.endswith("/compressed") else t
                info_conns.append(
                    w.add_connection(base.rsplit("/", 1)[0] + "/camera_info", info_type, typestore=store)
                )
        for t in extra_topics:
            w.add_connection(t, "std_msgs/msg/String", typestore=store)
        fields = camera_infos(seq.rig, distortion)
        for i in range(len(seq)):
            t_ns = T0_NS + PERIOD_NS * i
            stamps.append(t_ns)
            for cam, (imgs, conn) in enumerate(zip((seq.left, seq.right), img_conns)):
                if cam == 1 and i == drop_right:
                    continue
                t = t_ns + (right_lag_ns if cam == 1 else 0)
                stamp = ts["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
                header = (
                    ts["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=f"cam{cam}")
                    if ros1
                    else ts["std_msgs/msg/Header"](stamp=stamp, frame_id=f"cam{cam}")
                )
                msg = _image_msg(store, imgs[i], encoding, header, compressed)
                w.write(conn, t, serialize(msg, img_type))
                if camera_info:
                    f = fields[cam]
                    roi = ts["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    )
                    # ROS 1 spells the matrices D K R P, ROS 2 d k r p.
                    mats = dict(zip("DKRP" if ros1 else "dkrp", (np.array(f[k]) for k in "dkrp")))
                    info = ts[info_type](
                        header=header,
                        height=f["height"],
                        width=f["width"],
                        distortion_model="plumb_bob",
                        binning_x=0,
                        binning_y=0,
                        roi=roi,
                        **mats,
                    )
                    w.write(info_conns[cam], t, serialize(info, info_type))
    if kind == "mcap_file":
        (mcap,) = folder.glob("*.mcap")
        shutil.move(mcap, path)
        shutil.rmtree(folder)
    return stamps
