"""Type stubs of the compiled extension (checked with mypy.stubtest)."""

import os
import types
from typing import List, Optional, Sequence, Tuple, Union, final

import numpy as np
import numpy.typing as npt

_Image = npt.NDArray[np.uint8]
_ArrayLike = Union[npt.ArrayLike, Sequence[Sequence[float]]]
_Path = Union[str, "os.PathLike[str]"]

__version__: str
synth: types.ModuleType
_stages: types.ModuleType
_ros: types.ModuleType

class StereoVOError(RuntimeError):
    """Base class of stereovo's own errors."""

class EstimationError(StereoVOError):
    """Motion could not be estimated."""

class ParseError(StereoVOError):
    """A calibration or trajectory file could not be parsed (message names file, line, field)."""

class ImageDecodeError(StereoVOError):
    """An image file could not be decoded."""

class BagError(StereoVOError):
    """A ROS bag or MCAP file could not be read as a stereo recording."""

@final
class Camera:
    """A pinhole camera. Pixel (0, 0) is the centre of the top-left pixel."""

    def __new__(cls, K: _ArrayLike, width: int, height: int) -> "Camera": ...
    @staticmethod
    def from_physical(
        focal_length: float,
        pixel_width: float,
        pixel_height: float,
        width: int,
        height: int,
        principal_point: Optional[Tuple[float, float]] = None,
    ) -> "Camera":
        """From focal length and pixel size in one unit (fx = f / pixel_width); the principal
        point defaults to the image centre ((W-1)/2, (H-1)/2)."""
    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def K(self) -> npt.NDArray[np.float64]: ...

@final
class StereoRig:
    """Two cameras and T_right_left, which maps left-camera points into the right camera."""

    def __new__(cls, left: Camera, right: Camera, T_right_left: _ArrayLike) -> "StereoRig": ...
    @staticmethod
    def rectified(K: _ArrayLike, baseline: float, width: int, height: int) -> "StereoRig":
        """An already rectified pair sharing K, the right camera `baseline` to the right."""
    @staticmethod
    def from_file(
        path: _Path, format: Optional[str] = None, image_size: Optional[Tuple[int, int]] = None
    ) -> "StereoRig":
        """KITTI calib.txt (needs image_size=(width, height)), OpenCV stereo YAML, Kalibr camchain
        or a stereovo rig file (.toml/.yaml); format is detected unless given ("kitti", "toml",
        "yaml", "opencv", "kalibr"). A principal point outside the image raises ValueError; one
        more than 15 % of the size from the centre issues a UserWarning (images of another size
        than calibrated?)."""
    @staticmethod
    def from_ros(left: _Path, right: _Path) -> "StereoRig":
        """From the two ROS camera_info YAML files of a calibrated pair."""
    @property
    def left(self) -> Camera: ...
    @property
    def right(self) -> Camera: ...
    @property
    def T_right_left(self) -> npt.NDArray[np.float64]: ...
    @property
    def baseline(self) -> float: ...
    @property
    def is_rectified(self) -> bool: ...
    def to_toml(self) -> str:
        """The rig in stereovo's TOML rig-file format."""

@final
class PreprocessParams:
    equalize_histogram: bool
    denoise_sigma: float
    def __new__(cls) -> "PreprocessParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class HarrisParams:
    k: float
    sigma: float
    truncate: float
    nms_radius: int
    quality: float
    bucket_size: Optional[int]
    """Bucket side (px); 0 disables bucketing; None derives it from the image (`buckets` squares)."""
    buckets: int
    max_per_bucket: int
    max_corners: int
    border: int
    subpixel: bool
    half_resolution: bool
    def __new__(cls) -> "HarrisParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class StereoParams:
    radius: int
    min_disparity: int
    max_disparity: Optional[int]
    """None: f / scene.min_depth_baselines for the rig, within the image."""
    min_score: float
    uniqueness_margin: float
    lr_tolerance: float
    min_patch_std: float
    lr_search_radius: int
    local_ranges: bool
    def __new__(cls) -> "StereoParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class LkParams:
    radius: int
    max_iterations: int
    epsilon: float
    max_shift: float
    def __new__(cls) -> "LkParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class TemporalParams:
    radius: int
    search_radius: Optional[int]
    """None: scene.max_flow of the image width."""
    search_radius_predicted: Optional[int]
    """None: scene.predicted_flow of the image width."""
    min_score: float
    uniqueness_margin: float
    circular_tolerance: float
    scale_aware: bool
    track: bool
    track_max_shift: float
    new_per_bucket: int
    def __new__(cls) -> "TemporalParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class MotionParams:
    ransac_iterations: int
    ransac_confidence: float
    inlier_threshold: float
    min_inliers: int
    seed: int
    uncertainty_weighting: bool
    refine: bool
    refine_iterations: int
    huber: float
    refine_structure: bool
    estimate_disparity_offset: bool
    adaptive_threshold: bool
    principal_point_sigma: float
    baseline_sigma: float
    rotation_sigma: float
    rotation_drift_sigma: float
    def __new__(cls) -> "MotionParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class KeyframeParams:
    min_flow_px: float
    def __new__(cls) -> "KeyframeParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class WindowParams:
    """The sliding-window bundle adjustment over keyframes (size 0: frame to frame)."""

    size: int
    parallax: float
    min_tracked_fraction: float
    max_frames: int
    landmarks: int
    iterations: int
    huber: float
    odometry_edges: bool
    edge_weight: float
    gate_px: float
    gate_spread: float
    affine: bool
    def __new__(cls) -> "WindowParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class SceneParams:
    """Unit-free scene limits from which the pixel search ranges follow for any rig."""

    min_depth_baselines: float
    max_flow: float
    predicted_flow: float
    def __new__(cls) -> "SceneParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class CheckParams:
    """The per-frame self-check of StereoOdometry."""

    enabled: bool
    min_inlier_fraction: float
    min_ratio_fraction: float
    prediction_gate: float
    min_step_change: float
    min_rotation_change_deg: float
    history: int
    def __new__(cls) -> "CheckParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class SelfCalParams:
    """The self-calibration of the disparity offset (the right camera's cx or convergence)."""

    enabled: bool
    prior_sigma_deg: float
    max_pair_sigma_deg: float
    min_pairs: int
    apply_sigmas: float
    min_correction_deg: float
    converged_sigma_deg: float
    min_row_correction_px: float
    def __new__(cls) -> "SelfCalParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class ScaleSpaceParams:
    """Multi-scale corners, matched when a frame has no usable motion prior."""

    enabled: bool
    levels: int
    max_level_step: int
    def __new__(cls) -> "ScaleSpaceParams": ...
    def to_dict(self) -> dict[str, object]: ...

@final
class SelfCheck:
    """The self-check's findings for one frame."""

    @property
    def weak_inliers(self) -> bool: ...
    @property
    def weak_ratio(self) -> bool: ...
    @property
    def prediction(self) -> bool: ...
    @property
    def first_failed(self) -> bool: ...
    @property
    def retried(self) -> bool: ...
    @property
    def guided(self) -> bool:
        """Tracking from the re-match's motion, or from a seed, placed the frame (the prediction had missed)."""
    @property
    def rejected(self) -> bool: ...
    @property
    def rival(self) -> bool:
        """The matches the motion rejected agree on another motion, nearer the constant-velocity prediction (the check fired on it)."""
    @property
    def thin_translation(self) -> bool:
        """The translation rests on a few points: without the three inliers that inform it most its sigma exceeds a fortieth of the step (of the baseline, for shorter steps), or the rest put the motion far from it (the check fired on it)."""
    @property
    def fired(self) -> bool: ...

@final
class CalibrationHealth:
    """How well the calibration fits the images, measured on the first stereo pair."""

    @property
    def row_offset_px(self) -> float: ...
    @property
    def row_spread_px(self) -> float: ...
    @property
    def negative_fraction(self) -> float: ...
    @property
    def matches(self) -> int: ...
    @property
    def sampled(self) -> int: ...
    @property
    def warning(self) -> Optional[str]: ...
    @property
    def matched_on_rows(self) -> int: ...
    @property
    def row_band_px(self) -> int: ...
    @property
    def row_fit(self) -> Optional[RowFit]: ...

@final
class RowFit:
    """The rows' offsets of the first pair fitted by a small turn of the right camera (pitch,
    yaw, roll, rectified axes) and a shift of its rows (a cy error)."""

    @property
    def rotation_deg(self) -> tuple[float, float, float]: ...
    @property
    def sigma_deg(self) -> tuple[float, float, float]: ...
    @property
    def shift_px(self) -> float: ...
    @property
    def shift_sigma_px(self) -> float: ...
    @property
    def residual_px(self) -> float: ...
    @property
    def used(self) -> int: ...

@final
class RowCorrection:
    """The rows' correction the first pair led to: the right camera turned and its cy moved,
    and the run rectified with the corrected rig."""

    @property
    def pitch_deg(self) -> float: ...
    @property
    def pitch_sigma_deg(self) -> float: ...
    @property
    def yaw_from_rows_deg(self) -> float: ...
    @property
    def yaw_from_rows_sigma_deg(self) -> float: ...
    @property
    def roll_deg(self) -> float: ...
    @property
    def roll_sigma_deg(self) -> float: ...
    @property
    def cy_px(self) -> float: ...
    @property
    def cy_sigma_px(self) -> float: ...
    @property
    def rectified(self) -> bool: ...
    @property
    def rows_before_px(self) -> float: ...
    @property
    def rows_after_px(self) -> float: ...
    @property
    def matches(self) -> int: ...
    def summary(self) -> str:
        """One line: the parts applied and the rows before and after."""

@final
class CalibrationEstimate:
    """What the self-calibration knows of the disparity offset."""

    @property
    def disparity_offset_px(self) -> float: ...
    @property
    def disparity_offset_sigma_px(self) -> float: ...
    @property
    def disparity_curvature_px(self) -> float: ...
    @property
    def disparity_curvature_sigma_px(self) -> float: ...
    @property
    def convergence_deg(self) -> float: ...
    @property
    def convergence_sigma_deg(self) -> float: ...
    @property
    def cx_error_px(self) -> float: ...
    @property
    def cx_error_sigma_px(self) -> float: ...
    @property
    def applied_px(self) -> float: ...
    @property
    def applied_curvature_px(self) -> float: ...
    @property
    def convergence_from_rows_deg(self) -> Optional[float]: ...
    @property
    def convergence_from_rows_sigma_deg(self) -> float: ...
    @property
    def convergence_confirmed(self) -> bool: ...
    @property
    def applied_at(self) -> Optional[int]: ...
    @property
    def first_applied_at(self) -> Optional[int]: ...
    @property
    def rescaled_from(self) -> Optional[int]: ...
    @property
    def corrections(self) -> int: ...
    @property
    def frames_used(self) -> int: ...
    @property
    def frames_held(self) -> int: ...
    @property
    def converged(self) -> bool: ...
    @property
    def observed(self) -> bool: ...
    @property
    def blocked(self) -> Optional[str]: ...
    @property
    def warning(self) -> Optional[str]: ...
    @property
    def rows(self) -> Optional[RowCorrection]: ...
    def summary(self) -> str:
        """One line: what was estimated and applied, and how sure."""

@final
class Params:
    """All pipeline parameters, nested by stage; defaults come from Rust."""

    preprocess: PreprocessParams
    harris: HarrisParams
    stereo: StereoParams
    lk: LkParams
    temporal: TemporalParams
    motion: MotionParams
    keyframe: KeyframeParams
    window: WindowParams
    scene: SceneParams
    check: CheckParams
    selfcal: SelfCalParams
    scale_space: ScaleSpaceParams
    threads: int
    """Worker threads: 1 = single-threaded, 0 = all cores (results are identical)."""
    def __new__(cls) -> "Params": ...
    @staticmethod
    def paper_rig() -> "Params":
        """The paper's rig with its pixel ranges written out (what the defaults derive for it)."""
    @staticmethod
    def paper_quest() -> "Params":
        """The paper's pure QUEST (no uncertainty weighting, no reprojection refinement)."""
    def to_toml(self) -> str:
        """The parameters as TOML, each field under its description (what `stereovo params`
        prints); pixel ranges left unset are written commented out."""
    @staticmethod
    def from_toml(text: str) -> "Params":
        """Parameters from TOML text: missing fields keep their defaults; an unknown key or a
        wrong type raises ParseError naming the line and the field."""
    @staticmethod
    def from_file(path: _Path) -> "Params":
        """Parameters from a TOML file (for example configs/paper_rig.toml)."""
    @staticmethod
    def field_names() -> List[str]:
        """Every field's dotted name ('threads', 'stereo.max_disparity', ...)."""
    def __eq__(self, value: object, /) -> bool: ...
    def validate(self) -> None:
        """Raises ValueError naming the first invalid field."""

@final
class PoseEstimate:
    """Motion of the left camera between two stereo frames: P_cur = R @ P_ref + t."""

    @property
    def rotation(self) -> npt.NDArray[np.float64]: ...
    @property
    def translation(self) -> npt.NDArray[np.float64]: ...
    @property
    def pose(self) -> npt.NDArray[np.float64]:
        """4x4 pose of the current left camera in the reference left camera."""
    @property
    def motion(self) -> npt.NDArray[np.float64]:
        """4x4 [R t; 0 1]."""
    @property
    def quaternion(self) -> Tuple[float, float, float, float]:
        """(w, x, y, z) of rotation."""
    @property
    def euler_deg(self) -> Tuple[float, float, float]:
        """(theta, phi, psi) about X, Y, Z in degrees; R = Rz(psi) Ry(phi) Rx(theta)."""
    @property
    def ok(self) -> bool: ...
    @property
    def status(self) -> str:
        """'ok', 'few_matches', 'degenerate' or 'lost'."""
    @property
    def reason(self) -> str:
        """Why the frame was not ok, in words with the numbers ('' when ok)."""
    @property
    def failure(self) -> Optional[str]:
        """The kind of failure ('few_features', 'few_matches', 'few_correspondences',
        'no_hypothesis', 'few_inliers', 'few_inliers_after_refinement', 'zero_weights', 'quest',
        'rejected_by_check'); None when ok."""
    @property
    def num_features(self) -> int: ...
    @property
    def num_matches(self) -> int: ...
    @property
    def num_inliers(self) -> int: ...
    @property
    def rms_error(self) -> float: ...
    @property
    def points(self) -> npt.NDArray[np.float64]:
        """(N, 3) inlier 3-D points in the current left camera frame."""
    @property
    def disparity_offset(self) -> float:
        """Disparity offset (px) estimated with motion.estimate_disparity_offset, else 0."""
    @property
    def covariance(self) -> Optional[npt.NDArray[np.float64]]:
        """(6, 6) covariance of xi = (tx, ty, tz, rx, ry, rz), T_true = pose @ exp(xi), of the
        measurement against reference_frame (the bundle adjustment's, with errors common to the
        frame's points and what its residuals show beyond them); None when not ok or without the
        bundle adjustment."""
    @property
    def systematic_factor(self) -> Optional[npt.NDArray[np.float64]]:
        """(6, 7) response of the motion to errors that are the same in every frame, at their
        spreads (columns: principal point in u, in v, baseline, rotation size, rotation drift
        about x, y, z; motion.principal_point_sigma, baseline_sigma, rotation_sigma,
        rotation_drift_sigma), in the perturbation of
        covariance, which leaves them out. A chain of motions sums these (moved by the
        adjoint) and adds G @ G.T of the sum G. None when covariance is."""
    @property
    def mean_flow(self) -> float:
        """Mean inlier image motion from the reference frame (px)."""
    @property
    def reference_frame(self) -> int:
        """Index of the (key) frame the motion was measured against."""
    @property
    def repeated(self) -> bool:
        """The pair repeated the previous frame's pixel for pixel: ok, zero motion, no
        covariance, the tracking state untouched."""
    @property
    def check(self) -> SelfCheck:
        """What the per-frame self-check of StereoOdometry found."""

@final
class StereoOdometry:
    """Visual odometry over a sequence of stereo pairs."""

    def __new__(cls, rig: StereoRig, params: Optional[Params] = None) -> "StereoOdometry": ...
    def process(self, left: _Image, right: _Image) -> Optional[PoseEstimate]:
        """None for the first frame, else the motion from the previous frame.

        A C-contiguous 2-D uint8 array is read in place while the call runs, with the GIL
        released: another thread must not write to it meanwhile. Other layouts are copied."""
    @property
    def trajectory(self) -> npt.NDArray[np.float64]:
        """(N, 4, 4) poses of left camera i in left camera 0. With the sliding window
        (`params.window.size > 0`) the poses of frames still in it are refined as later frames arrive: read
        them again, or take only the first `final_frames`."""
    def pose(self, index: int = -1) -> npt.NDArray[np.float64]:
        """4x4 pose of left camera `index` (negative: from the end) in left camera 0, without
        copying the whole trajectory; IndexError outside it."""
    @property
    def final_frames(self) -> int:
        """How many of the first frames are final: their poses in `trajectory` no longer
        change. With the sliding window (`params.window.size > 0`) a frame's
        pose is refined while its keyframe is in the window; with `size = 0` every frame is
        final at once."""
    @property
    def statuses(self) -> list[str]: ...
    @property
    def params(self) -> Params:
        """The parameters in use, with every pixel range derived from the rig."""
    @property
    def calibration_health(self) -> Optional[CalibrationHealth]:
        """Measured on the first pair; None before it."""
    @property
    def calibration_estimate(self) -> Optional[CalibrationEstimate]:
        """The self-calibration's estimate; None with selfcal.enabled = False."""
    def refined_rig(self) -> StereoRig:
        """The rig as given with the estimated disparity offset moved into the right camera's cx."""
    @property
    def warnings(self) -> list[str]:
        """Warnings about the input so far: a calibration that does not fit the images, and
        what the self-calibration corrected or could not observe."""
    def skip_frame(self) -> None:
        """Records an unreadable input frame: extrapolated pose, status 'lost'."""
    def save_trajectory(
        self, path: _Path, format: str = "kitti", timestamps: Optional[Sequence[float]] = None
    ) -> None: ...
    def reset(self) -> None: ...
    def __len__(self) -> int: ...

@final
class Evaluation:
    """Trajectory metrics: KITTI devkit segments, final drift, RPE, ATE."""

    @property
    def frames(self) -> int: ...
    @property
    def path_length(self) -> float: ...
    @property
    def final_drift_percent(self) -> float: ...
    @property
    def final_rotation_error_deg(self) -> float: ...
    @property
    def mean_rpe_rotation_deg(self) -> float: ...
    @property
    def mean_rpe_translation(self) -> float: ...
    @property
    def max_rpe_rotation_deg(self) -> float: ...
    @property
    def ate_rmse(self) -> float: ...
    @property
    def kitti_translation_percent(self) -> Optional[float]: ...
    @property
    def kitti_rotation_deg_per_m(self) -> Optional[float]: ...
    @property
    def rpe_translation(self) -> npt.NDArray[np.float64]:
        """(N-1,) per-frame relative translation error; entry 0 is frame 0 -> 1."""
    @property
    def rpe_rotation_deg(self) -> npt.NDArray[np.float64]:
        """(N-1,) per-frame relative rotation error (deg); entry 0 is frame 0 -> 1."""

def estimate_pose(
    ref_left: _Image,
    ref_right: _Image,
    cur_left: _Image,
    cur_right: _Image,
    rig: StereoRig,
    params: Optional[Params] = None,
) -> PoseEstimate:
    """Motion of the left camera from a reference stereo pair to a current one.

    C-contiguous 2-D uint8 arrays are read in place, as in `StereoOdometry.process`."""

def quest(
    v_cur: _ArrayLike, v_ref: _ArrayLike, weights: Optional[Sequence[float]] = None
) -> Tuple[float, float, float, float]:
    """QUEST: (w, x, y, z) of R minimising sum w_i |v_cur_i - R v_ref_i|^2."""

def evaluate(
    gt: npt.ArrayLike, est: npt.ArrayLike, start: int = 0, end: Optional[int] = None
) -> Evaluation:
    """Evaluates (N, 4, 4) estimated poses against (N, 4, 4) ground truth; with `start`/`end`,
    only frames start..=end, both trajectories re-based on frame `start`."""

def load_image(path: _Path) -> _Image:
    """Reads a PNG, PGM, JPEG or TIFF image file as a 2-D uint8 array (colour converted to grey,
    16 bits scaled to 8)."""

@final
class Recording:
    """A recording opened from one path: `rig`, `times` (s), and its stereo pairs by index
    (`rec[i]` is `(left, right, time)`, the images as 2-D uint8 arrays; iterate with `for`)."""

    @property
    def kind(self) -> str:
        """What the source was recognised as: "asl", "kitti", "kitti_raw", "rosbag1",
        "rosbag2_sqlite3", "rosbag2_mcap" or "mcap"."""
    @property
    def rig(self) -> StereoRig:
        """The calibration that came with the recording (or the one given as `calib`)."""
    @property
    def times(self) -> npt.NDArray[np.float64]:
        """Time of each pair's left image (s)."""
    @property
    def unpaired(self) -> List[str]:
        """Frames without a partner in the other camera (left out), as "camera: stamp_ns"."""
    def __len__(self) -> int: ...
    def __iter__(self) -> RecordingIterator: ...
    def __getitem__(self, key: int, /) -> Tuple[_Image, _Image, float]: ...

@final
class RecordingIterator:
    """Iterates a recording's pairs in order (a bag is decoded on a second thread)."""

    def __iter__(self) -> RecordingIterator: ...
    def __next__(self) -> Tuple[_Image, _Image, float]: ...

def open_recording(
    path: _Path,
    *,
    left_topic: Optional[str] = None,
    right_topic: Optional[str] = None,
    max_stamp_diff: Optional[float] = None,
    calib: Optional[_Path] = None,
) -> Recording:
    """Opens the recording at `path`: an EuRoC/TUM-VI ASL folder (`mav0/` or its parent), a KITTI
    odometry sequence folder (`calib.txt`, `image_0/` + `image_1/`, optional `times.txt`), a
    KITTI raw `_sync` or `_extract` drive (calibrated by `../calib_cam_to_cam.txt`), a ROS 1
    `.bag`, a ROS 2 bag folder (`metadata.yaml`, sqlite3 or MCAP) or a `.mcap` file. For bags:
    `left_topic` / `right_topic` (default: the one pair of left/right image topics),
    `max_stamp_diff` (s, default half the median frame period); `calib` replaces the
    recording's calibration (a bag's `CameraInfo`)."""

def load_trajectory(path: _Path) -> npt.NDArray[np.float64]:
    """Reads a KITTI or TUM trajectory file as (N, 4, 4) poses."""

def load_ground_truth(
    path: _Path,
) -> Tuple[npt.NDArray[np.float64], Optional[npt.NDArray[np.float64]]]:
    """Reads a ground-truth file as `stereovo eval` does: (N, 4, 4) poses and their times (s), or
    None for a KITTI file. EuRoC's `state_groundtruth_estimate0/data.csv` gives cam0's poses
    through `mav0/cam0/sensor.yaml`'s `T_BS`; a TUM file its own times."""

def save_trajectory(
    path: _Path,
    poses: _ArrayLike,
    format: str = "kitti",
    timestamps: Optional[Sequence[float]] = None,
) -> None:
    """Writes (N, 4, 4) poses as a KITTI (12 numbers a line) or TUM (t tx ty tz qx qy qz qw)
    trajectory file; TUM timestamps (s) default to the frame index."""

def _cli_main(argv: list[str]) -> int: ...
