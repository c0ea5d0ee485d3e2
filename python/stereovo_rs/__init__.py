"""stereovo: stereo visual odometry with a Rust core.

Conventions: camera axes x right, y down, z forward; ``T_a_b`` maps points of frame b into
frame a; motions are reported for the physical left camera in its own axes, as
``P_cur = R @ P_ref + t``; ``pose`` is the current left camera in the reference one.
"""

from ._stereovo_rs import (
    CalibrationHealth,
    Camera,
    CheckParams,
    EstimationError,
    Evaluation,
    HarrisParams,
    ImageDecodeError,
    KeyframeParams,
    LkParams,
    MotionParams,
    Params,
    ParseError,
    PoseEstimate,
    PreprocessParams,
    SceneParams,
    SelfCheck,
    StereoOdometry,
    StereoParams,
    StereoRig,
    StereoVOError,
    TemporalParams,
    estimate_pose,
    evaluate,
    load_image,
    load_trajectory,
    quest,
)
from . import synth

__all__ = [
    "CalibrationHealth",
    "Camera",
    "CheckParams",
    "EstimationError",
    "Evaluation",
    "HarrisParams",
    "ImageDecodeError",
    "KeyframeParams",
    "LkParams",
    "MotionParams",
    "Params",
    "ParseError",
    "PoseEstimate",
    "PreprocessParams",
    "SceneParams",
    "SelfCheck",
    "StereoOdometry",
    "StereoParams",
    "StereoRig",
    "StereoVOError",
    "TemporalParams",
    "estimate_pose",
    "evaluate",
    "load_image",
    "load_trajectory",
    "quest",
    "synth",
]
