"""The project's deterministic synthetic stereo renderer (textured planes and boxes, known poses).

Thin typed wrappers over the Rust renderer in ``src/synth/``.
"""

import os
from pathlib import Path
from typing import Any, List, Optional, Tuple

import numpy as np
import numpy.typing as npt

from . import _stereovo_rs
from ._stereovo_rs import StereoRig

_s: Any = _stereovo_rs.synth
SyntheticSequence = _s.SyntheticSequence


def paper_rig() -> StereoRig:
    """The paper's toed-in rig: f = 0.85 cm, 4.65 um pixels, 1392x1040, baseline 20 cm (units cm)."""
    rig: StereoRig = _s.paper_rig()
    return rig


def paper_cases() -> List[Tuple[str, npt.NDArray[np.float64]]]:
    """The paper's four motions as (name, 4x4 rover motion)."""
    cases: List[Tuple[str, npt.NDArray[np.float64]]] = _s.paper_cases()
    return cases


def render_paper_scene(
    rover_poses: npt.ArrayLike,
    supersample: int = 2,
    noise_sigma: float = 0.0,
    seed: int = 1,
    rig: Optional[StereoRig] = None,
) -> Any:
    """Renders the paper's scene with the rover at each (N, 4, 4) pose, through the paper's rig or
    through ``rig`` (its left camera on the paper's left mount; a rig read from a file renders
    with its lens distortion); returns a SyntheticSequence with ``left``, ``right`` (lists of
    uint8 arrays), ``poses`` (ground truth) and ``rig``."""
    return _s.render_paper_scene(np.asarray(rover_poses, dtype=np.float64), supersample, noise_sigma, seed, rig)


def paper_rover(frames: int = 12) -> Any:
    """The paper's toed-in rig driving 3 cm a frame over gravel towards boxes (the criterion
    bench's paper-rig sequence), as a SyntheticSequence."""
    return _s.paper_rover(frames)


def demo_sequence(frames: int = 16) -> Any:
    """The embedded demo sequence that ``stereovo demo`` runs."""
    return _s.demo_sequence(frames)


def car(frames: int = 20) -> Any:
    """A KITTI-like rectified rig (1241x376, f = 718.9 px, 0.54 m baseline; units m) driving 1 m
    a frame down a street between brick walls and parked cars, as a SyntheticSequence."""
    return _s.car(frames)


def write_kitti_sequence(seq: Any, folder: "str | os.PathLike[str]", rate_hz: float = 10.0) -> Path:
    """Writes a sequence of a rectified rig as a KITTI odometry folder that `stereovo run` and
    `open_recording` read: `calib.txt` (P0 and P1), `image_0/` and `image_1/` (PGM),
    `times.txt` (``rate_hz``) and the ground truth `poses.txt`. Returns the folder."""
    rig = seq.rig
    if not rig.is_rectified:
        raise ValueError("a KITTI folder holds rectified images: this sequence's rig is not rectified")
    d = Path(folder)
    for sub in ("image_0", "image_1"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    k = rig.left.K
    p1 = np.hstack([k, (k @ np.array([-rig.baseline, 0.0, 0.0]))[:, None]])
    p0 = np.hstack([k, np.zeros((3, 1))])
    (d / "calib.txt").write_text("".join(" ".join(f"{v:.12e}" for v in p.reshape(-1)) + "\n" for p in (p0, p1)))
    for i, (l, r) in enumerate(zip(seq.left, seq.right)):
        for sub, img in (("image_0", l), ("image_1", r)):
            h, w = img.shape
            (d / sub / f"{i:06d}.pgm").write_bytes(b"P5\n%d %d\n255\n" % (w, h) + np.ascontiguousarray(img).tobytes())
    (d / "times.txt").write_text("".join(f"{i / rate_hz:.6e}\n" for i in range(len(seq))))
    poses = np.asarray(seq.poses)
    (d / "poses.txt").write_text("".join(" ".join(f"{v:.12e}" for v in p[:3, :].reshape(-1)) + "\n" for p in poses))
    return d
