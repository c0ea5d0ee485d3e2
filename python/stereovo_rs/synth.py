"""The project's deterministic synthetic stereo renderer (textured planes and boxes, known poses).

Thin typed wrappers over the Rust renderer in ``src/synth/``.
"""

from typing import Any, List, Tuple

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
    rover_poses: npt.ArrayLike, supersample: int = 2, noise_sigma: float = 0.0, seed: int = 1
) -> Any:
    """Renders the paper's scene with the rover at each (N, 4, 4) pose; returns a SyntheticSequence
    with ``left``, ``right`` (lists of uint8 arrays), ``poses`` (ground truth) and ``rig``."""
    return _s.render_paper_scene(np.asarray(rover_poses, dtype=np.float64), supersample, noise_sigma, seed)


def paper_rover(frames: int = 12) -> Any:
    """The paper's toed-in rig driving 3 cm a frame over gravel towards boxes (the criterion
    bench's paper-rig sequence), as a SyntheticSequence."""
    return _s.paper_rover(frames)


def demo_sequence(frames: int = 16) -> Any:
    """The embedded demo sequence that ``stereovo demo`` runs."""
    return _s.demo_sequence(frames)
