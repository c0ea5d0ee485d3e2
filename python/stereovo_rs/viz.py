"""Logs a run for the rerun viewer (https://rerun.io): camera poses and images, each frame's
inlier 3-D points in the world (camera-0) frame, and the estimated and ground-truth paths.
Needs the optional extra ``pip install 'stereovo-rs[rerun]'``; nothing else depends on it."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

from ._stereovo_rs import Params, StereoOdometry, StereoRig

_PathLike = Union[str, Path]


def record_rerun(
    frames: Iterable[Tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]],
    rig: StereoRig,
    out: _PathLike,
    params: Optional[Params] = None,
    gt: Optional[npt.NDArray[np.float64]] = None,
    log_images: bool = True,
) -> StereoOdometry:
    """Runs odometry over `frames` and writes a .rrd recording to `out`; returns the odometry
    (its trajectory can then be saved as usual)."""
    try:
        import rerun as rr
    except ImportError as e:  # pragma: no cover - depends on the optional extra
        raise ImportError("rerun logging needs rerun-sdk: pip install 'stereovo-rs[rerun]'") from e
    rec = rr.RecordingStream("stereovo")
    rec.save(str(out))
    rec.log("world", rr.ViewCoordinates.RDF, static=True)  # x right, y down, z forward
    cam = rig.left
    vo = StereoOdometry(rig, params)
    path = []
    for i, (left, right) in enumerate(frames):
        rec.set_time("frame", sequence=i)
        est = vo.process(left, right)
        pose = vo.trajectory[-1]
        path.append(pose[:3, 3].copy())
        rec.log("world/camera", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        rec.log("world/camera/image", rr.Pinhole(image_from_camera=cam.K, width=cam.width, height=cam.height))
        if log_images:
            rec.log("world/camera/image", rr.Image(left))
        if est is not None:
            rec.log("status", rr.TextLog(f"{est.status}: {est.num_inliers} inliers, {est.rms_error:.3f} px"))
            if len(est.points):
                world = est.points @ pose[:3, :3].T + pose[:3, 3]
                rec.log("world/points", rr.Points3D(world, radii=0.01 * float(np.median(np.abs(est.points[:, 2]))) or None))
        rec.log("world/trajectory/estimate", rr.LineStrips3D([np.array(path)], colors=[[30, 120, 255]]))
        if gt is not None and i < len(gt):
            rec.log("world/trajectory/ground_truth", rr.LineStrips3D([gt[: i + 1, :3, 3]], colors=[[40, 40, 40]]))
    rec.flush()
    return vo
