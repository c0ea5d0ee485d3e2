//! Recordings as users keep them, opened from one path:
//! - an EuRoC / TUM-VI folder in ASL layout (`mav0/` or its parent: `cam0/` and `cam1/`, each
//!   with `data.csv` of `timestamp [ns], filename`, the images under `data/`, and a
//!   `sensor.yaml`). The two cameras are paired by timestamp (exactly, or within half the
//!   median frame period); frames without a partner are left out and counted;
//! - a KITTI odometry sequence folder: `image_0/` + `image_1/` (or `image_l/` + `image_r/`),
//!   `calib.txt` (labelled P0..P3 or the two unlabelled lines) and an optional `times.txt`
//!   (one time in s per frame; else the frame index);
//! - a KITTI raw `…_drive_NNNN_sync` folder: `image_00/data` + `image_01/data` (rectified grey
//!   cameras) with their `timestamps.txt`, calibrated by `../calib_cam_to_cam.txt`
//!   (`P_rect_00`, `P_rect_01`, `S_rect_00`); or a `…_extract` folder (raw, distorted images,
//!   paired by their own timestamps; `K_0x`, `D_0x`, `S_0x`, `R_0x`/`T_0x` of the same file);
//! - a ROS 1 `.bag`, a ROS 2 bag folder (`metadata.yaml`; sqlite3 or MCAP storage) or a `.mcap`
//!   file, with the left/right image topics found by name or given (`recording/bag/mod.rs`
//!   says how), paired by header stamp and calibrated by their `CameraInfo`.
//!
//! A recording lists its pairs; [`Recording::read_pairs`] decodes them in order (a bag on a
//! second thread, which walks it once).

#[cfg(feature = "bags")]
mod bag;

use std::path::{Path, PathBuf};
#[cfg(feature = "bags")]
use std::sync::Arc;

use crate::base::error::{Error, Result};
use crate::base::image::{load_gray, GrayImage};
use crate::geometry::camera::StereoRig;
use crate::io::calib::kitti_raw::{parse_cam_to_cam, parse_cam_to_cam_raw};
use crate::io::calib::load_asl_rig;

/// Where one image of a recording is.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum ImageRef {
    /// An image file.
    File(PathBuf),
    /// A message of a bag: its topic and its number in the bag's storage order.
    Message {
        /// The topic.
        topic: String,
        /// The message's number among all of the bag's messages, in storage order.
        index: u64,
    },
}

impl std::fmt::Display for ImageRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::File(p) => write!(f, "{}", p.display()),
            Self::Message { topic, index } => write!(f, "{topic} (message {index})"),
        }
    }
}

/// One stereo pair of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedPair {
    /// The left image.
    pub left: ImageRef,
    /// The right image.
    pub right: ImageRef,
    /// Time of the left image (s).
    pub time: f64,
}

/// A recording: its rig, and its stereo pairs in time order.
#[derive(Debug, Clone)]
#[non_exhaustive]
pub struct Recording {
    /// What the source was recognised as: `"asl"`, `"kitti"`, `"kitti_raw"`, `"rosbag1"`,
    /// `"rosbag2_sqlite3"`, `"rosbag2_mcap"` or `"mcap"`.
    pub kind: &'static str,
    /// The calibration that came with it (or the one given in [`RecordingOptions::calib`]).
    pub rig: StereoRig,
    /// The stereo pairs, in time order.
    pub pairs: Vec<RecordedPair>,
    /// Frames of either camera left without a partner, as `camera: timestamp (ns)`.
    pub unpaired: Vec<String>,
    #[cfg(feature = "bags")]
    bag: Option<Arc<bag::Bag>>,
}

/// A calibration file that replaces the recording's own.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct CalibOverride {
    /// The file (any format `stereovo run --calib` reads).
    pub path: PathBuf,
    /// Its format, when not detected.
    pub format: Option<crate::io::calib::CalibFormat>,
    /// The right camera's ROS camera_info file, when `path` is the left one's.
    pub right: Option<PathBuf>,
}

impl CalibOverride {
    /// A calibration file, format detected.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            format: None,
            right: None,
        }
    }
}

/// How to open a recording; the defaults detect everything.
#[derive(Debug, Clone, Default, PartialEq)]
#[non_exhaustive]
pub struct RecordingOptions {
    /// A bag's left image topic (found by name when not given).
    pub left_topic: Option<String>,
    /// A bag's right image topic (found by name, or from the left one, when not given).
    pub right_topic: Option<String>,
    /// Largest left-right stamp difference that pairs (s); half the median left frame period
    /// when not given.
    pub max_stamp_diff: Option<f64>,
    /// A calibration that replaces the recording's (which then need not have one).
    pub calib: Option<CalibOverride>,
}

/// What an opener found, before the calibration is settled.
struct Opened {
    kind: &'static str,
    rig: Option<StereoRig>,
    pairs: Vec<RecordedPair>,
    unpaired: Vec<String>,
    #[cfg(feature = "bags")]
    bag: Option<Arc<bag::Bag>>,
}

impl Opened {
    fn files(
        kind: &'static str,
        rig: Option<StereoRig>,
        pairs: Vec<RecordedPair>,
        unpaired: Vec<String>,
    ) -> Self {
        Self {
            kind,
            rig,
            pairs,
            unpaired,
            #[cfg(feature = "bags")]
            bag: None,
        }
    }
}

/// Opens the recording at `path`, recognised from its layout.
pub fn open_recording(path: &Path) -> Result<Recording> {
    open_recording_with(path, &RecordingOptions::default())
}

/// Opens the recording at `path` with topics, stamp tolerance or calibration given.
pub fn open_recording_with(path: &Path, opts: &RecordingOptions) -> Result<Recording> {
    if let Some(v) = opts.max_stamp_diff {
        if !(v > 0.0 && v.is_finite()) {
            return Err(Error::param(
                "max_stamp_diff",
                format!("must be > 0 s, got {v}"),
            ));
        }
    }
    let o = detect(path, opts)?;
    let rig = match (&opts.calib, o.rig) {
        (Some(c), _) => match &c.right {
            Some(r) => crate::io::calib::load_ros_pair(&c.path, r)?,
            None => {
                let (w, h) = o.first_size()?;
                crate::io::calib::load_rig(&c.path, c.format, Some((w, h)))?
            }
        },
        (None, Some(rig)) => rig,
        (None, None) => {
            return Err(Error::InvalidInput(format!(
                "{}: no calibration; give one (--calib FILE)",
                path.display()
            )))
        }
    };
    Ok(Recording {
        kind: o.kind,
        rig,
        pairs: o.pairs,
        unpaired: o.unpaired,
        #[cfg(feature = "bags")]
        bag: o.bag,
    })
}

impl Opened {
    /// The size of the first left image, which calibrations without one need.
    fn first_size(&self) -> Result<(usize, usize)> {
        let first = self
            .pairs
            .first()
            .ok_or_else(|| Error::InvalidInput("a recording without pairs".into()))?;
        let img = match &first.left {
            ImageRef::File(p) => load_gray(p)?,
            #[cfg(feature = "bags")]
            ImageRef::Message { .. } => match &self.bag {
                Some(b) => {
                    b.stream(&self.pairs[..1], 0)
                        .recv()
                        .map_err(|_| {
                            Error::InvalidInput("the first pair could not be read".into())
                        })??
                        .0
                }
                None => return Err(Error::InvalidInput("a message without its bag".into())),
            },
            #[cfg(not(feature = "bags"))]
            ImageRef::Message { .. } => {
                return Err(Error::InvalidInput("a message without its bag".into()))
            }
        };
        Ok((img.width(), img.height()))
    }
}

fn detect(path: &Path, opts: &RecordingOptions) -> Result<Opened> {
    #[cfg(feature = "bags")]
    if let Some(o) = bag::open(path, opts)? {
        return Ok(o);
    }
    #[cfg(not(feature = "bags"))]
    if path.join("metadata.yaml").is_file()
        || path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("bag") || e.eq_ignore_ascii_case("mcap"))
    {
        return Err(Error::InvalidInput(format!(
            "{}: ROS bags and MCAP need stereovo built with the `bags` feature",
            path.display()
        )));
    }
    for root in [path.join("mav0"), path.to_path_buf()] {
        if root.join("cam0/data.csv").is_file() {
            return open_asl(&root);
        }
    }
    if path.join("image_00/data").is_dir() && path.join("image_01/data").is_dir() {
        return open_kitti_raw(path, opts.calib.is_some());
    }
    if path.join("calib.txt").is_file() {
        for (l, r) in [("image_0", "image_1"), ("image_l", "image_r")] {
            if path.join(l).is_dir() && path.join(r).is_dir() {
                return open_kitti(path, l, r);
            }
        }
    }
    Err(Error::InvalidInput(format!(
        "{}: not a recording this version reads (an EuRoC/TUM-VI ASL folder: mav0/cam0/data.csv \
         and mav0/cam1/data.csv; a KITTI odometry sequence: calib.txt with image_0/ and \
         image_1/; a KITTI raw _sync or _extract drive; a ROS 1 .bag, a ROS 2 bag folder with \
         metadata.yaml, or a .mcap file); for two folders of images use --calib, --left and \
         --right",
        path.display()
    )))
}

/// A reader of a recording's pairs in order (see [`Recording::read_pairs`]).
pub struct PairReader {
    files: Vec<(PathBuf, PathBuf)>,
    next: usize,
    #[cfg(feature = "bags")]
    rx: Option<std::sync::mpsc::Receiver<Result<(GrayImage, GrayImage)>>>,
}

impl Iterator for PairReader {
    type Item = Result<(GrayImage, GrayImage)>;
    fn next(&mut self) -> Option<Self::Item> {
        #[cfg(feature = "bags")]
        if let Some(rx) = &self.rx {
            return rx.recv().ok();
        }
        let (l, r) = self.files.get(self.next)?;
        self.next += 1;
        Some(load_gray(l).and_then(|l| load_gray(r).map(|r| (l, r))))
    }
}

impl Recording {
    /// Two equally long lists of image files as a recording, timed by the frame index.
    pub fn from_image_lists(
        rig: StereoRig,
        lefts: Vec<PathBuf>,
        rights: Vec<PathBuf>,
    ) -> Result<Self> {
        if lefts.len() != rights.len() {
            return Err(Error::InvalidInput(format!(
                "{} left images but {} right images",
                lefts.len(),
                rights.len()
            )));
        }
        let o = folder_recording("images", Some(rig), lefts, rights, None);
        Ok(Self {
            kind: o.kind,
            rig,
            pairs: o.pairs,
            unpaired: o.unpaired,
            #[cfg(feature = "bags")]
            bag: None,
        })
    }

    /// The pairs from `start` on, decoded in order: one result per pair (an unreadable image
    /// is an `Err` for its pair, and the reading goes on).
    pub fn read_pairs(&self, start: usize) -> PairReader {
        #[cfg(feature = "bags")]
        if let Some(b) = &self.bag {
            return PairReader {
                files: Vec::new(),
                next: start,
                rx: Some(b.stream(&self.pairs, start)),
            };
        }
        let files = self
            .pairs
            .iter()
            .skip(start)
            .map(|p| match (&p.left, &p.right) {
                (ImageRef::File(l), ImageRef::File(r)) => (l.clone(), r.clone()),
                // Only bags hold messages, and they read above.
                (l, r) => (PathBuf::from(l.to_string()), PathBuf::from(r.to_string())),
            })
            .collect();
        PairReader {
            files,
            next: 0,
            #[cfg(feature = "bags")]
            rx: None,
        }
    }

    /// Pair `i`, decoded (a bag is read up to it: iterate with [`Recording::read_pairs`]).
    pub fn read_pair(&self, i: usize) -> Result<(GrayImage, GrayImage)> {
        if i >= self.pairs.len() {
            return Err(Error::InvalidInput(format!(
                "pair {i} of a recording of {}",
                self.pairs.len()
            )));
        }
        self.read_pairs(i)
            .next()
            .unwrap_or_else(|| Err(Error::InvalidInput(format!("pair {i} could not be read"))))
    }
}

fn open_kitti(root: &Path, l: &str, r: &str) -> Result<Opened> {
    let (lefts, rights) = image_folders(root, l, r)?;
    let first = crate::base::image::load_gray(&lefts[0])?;
    let rig = crate::io::calib::load_rig(
        &root.join("calib.txt"),
        Some(crate::io::calib::CalibFormat::Kitti),
        Some((first.width(), first.height())),
    )?;
    let times_path = root.join("times.txt");
    let times = times_path
        .is_file()
        .then(|| read_times(&times_path, lefts.len()))
        .transpose()?;
    Ok(folder_recording("kitti", Some(rig), lefts, rights, times))
}

/// The images of `root/l` and `root/r`, which must hold as many.
fn image_folders(root: &Path, l: &str, r: &str) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
    let (lefts, rights) = (list_images(&root.join(l))?, list_images(&root.join(r))?);
    if lefts.len() != rights.len() {
        return Err(Error::InvalidInput(format!(
            "{}: {} images in {l}/ but {} in {r}/",
            root.display(),
            lefts.len(),
            rights.len()
        )));
    }
    Ok((lefts, rights))
}

/// A recording of image folders paired by order, timed by `times` (the frame index without).
fn folder_recording(
    kind: &'static str,
    rig: Option<StereoRig>,
    lefts: Vec<PathBuf>,
    rights: Vec<PathBuf>,
    times: Option<Vec<f64>>,
) -> Opened {
    let times = times.unwrap_or_else(|| (0..lefts.len()).map(|i| i as f64).collect());
    let pairs = lefts
        .into_iter()
        .zip(rights)
        .zip(times)
        .map(|((left, right), time)| RecordedPair {
            left: ImageRef::File(left),
            right: ImageRef::File(right),
            time,
        })
        .collect();
    Opened::files(kind, rig, pairs, Vec::new())
}

/// EuRoC's ground truth, `mav0/state_groundtruth_estimate0/data.csv` (`timestamp [ns],
/// p_RS_R x y z [m], q_RS w x y z, ...`: the body in the world), as poses of cam0 in the world
/// through its `T_BS` (`mav0/cam0/sensor.yaml` beside it): T_W_cam0 = T_W_B · T_BS. Returns
/// the poses and their times (s), for association by timestamp.
pub fn load_euroc_groundtruth(csv: &Path) -> Result<(Vec<crate::geometry::pose::Pose>, Vec<f64>)> {
    let sensor = csv
        .parent()
        .and_then(Path::parent)
        .map(|m| m.join("cam0/sensor.yaml"))
        .filter(|p| p.is_file())
        .ok_or_else(|| {
            Error::InvalidInput(format!(
                "{}: EuRoC ground truth needs mav0/cam0/sensor.yaml beside it (its T_BS turns body \
                 poses into cam0's)",
                csv.display()
            ))
        })?;
    let text = std::fs::read_to_string(&sensor).map_err(|e| Error::io(&sensor, e))?;
    let t_bs = crate::io::calib::parse_asl_camera(&text, &sensor.display().to_string())?.t_body_cam;
    let text = std::fs::read_to_string(csv).map_err(|e| Error::io(csv, e))?;
    let (mut poses, mut times) = (Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .take(8)
            .map(|s| s.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| parse_err(csv, i + 1, "expected numbers"))?;
        if v.len() < 8 {
            return Err(parse_err(
                csv,
                i + 1,
                "expected timestamp, p x y z, q w x y z",
            ));
        }
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            v[4], v[5], v[6], v[7],
        ));
        let t_wb =
            nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(v[1], v[2], v[3]), q);
        poses.push(crate::geometry::pose::Pose(t_wb * t_bs));
        // Parsed as an integer: an f64 of 1.4e18 ns would lose the microseconds.
        let ns: i64 = line
            .split(',')
            .next()
            .and_then(|s| s.trim().parse().ok())
            .ok_or_else(|| parse_err(csv, i + 1, "timestamp must be an integer (ns)"))?;
        times.push(ns as f64 * 1e-9);
    }
    Ok((poses, times))
}

fn open_kitti_raw(drive: &Path, calib_given: bool) -> Result<Opened> {
    let name = drive
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()))
        .unwrap_or_default();
    let calib = drive.join("../calib_cam_to_cam.txt");
    if !calib.is_file() && !calib_given {
        return Err(Error::InvalidInput(format!(
            "{}: a KITTI raw drive is calibrated by calib_cam_to_cam.txt in the folder above it \
             (the date folder), not found at {}",
            drive.display(),
            calib.display()
        )));
    }
    if name.ends_with("_extract") {
        return open_kitti_extract(drive, (!calib_given).then_some(calib.as_path()));
    }
    let rig = (!calib_given)
        .then(|| parse_cam_to_cam(&calib))
        .transpose()?;
    let (lefts, rights) = image_folders(drive, "image_00/data", "image_01/data")?;
    let stamps = drive.join("image_00/timestamps.txt");
    let times = stamps
        .is_file()
        .then(|| read_datetimes(&stamps, lefts.len()))
        .transpose()?;
    Ok(folder_recording("kitti_raw", rig, lefts, rights, times))
}

/// A KITTI raw `_extract` drive: the grey cameras' raw, distorted images, each with its own
/// `timestamps.txt` (the cameras are not synchronised frame by frame: they pair by time), and
/// the raw calibration of `calib_cam_to_cam.txt`.
fn open_kitti_extract(drive: &Path, calib: Option<&Path>) -> Result<Opened> {
    let rig = calib.map(parse_cam_to_cam_raw).transpose()?;
    let cam = |c: &str| -> Result<Vec<(i64, PathBuf)>> {
        let images = list_images(&drive.join(c).join("data"))?;
        let stamps = read_datetimes(&drive.join(c).join("timestamps.txt"), images.len())?;
        let mut v: Vec<(i64, PathBuf)> = stamps
            .iter()
            .map(|t| (t * 1e9).round() as i64)
            .zip(images)
            .collect();
        v.sort_by_key(|r| r.0);
        Ok(v)
    };
    let (left, right) = (cam("image_00")?, cam("image_01")?);
    timed_files(
        "kitti_raw",
        rig,
        drive,
        &left,
        &right,
        ("image_00", "image_01"),
    )
}

/// Two cameras' `(stamp ns, image file)` lists paired by time (see [`pair_by_time`]) as a
/// recording; none paired is an error naming the folder and the cameras.
fn timed_files(
    kind: &'static str,
    rig: Option<StereoRig>,
    root: &Path,
    left: &[(i64, PathBuf)],
    right: &[(i64, PathBuf)],
    names: (&str, &str),
) -> Result<Opened> {
    let (pairs, unpaired) = pair_by_time(left, right, None, names);
    if pairs.is_empty() {
        return Err(Error::InvalidInput(format!(
            "{}: no {} frame has a {} frame at the same time",
            root.display(),
            names.0,
            names.1
        )));
    }
    let pairs = pairs
        .into_iter()
        .map(|(t, l, r)| RecordedPair {
            left: ImageRef::File(l),
            right: ImageRef::File(r),
            time: t as f64 * 1e-9,
        })
        .collect();
    Ok(Opened::files(kind, rig, pairs, unpaired))
}

/// KITTI raw `timestamps.txt`: one `YYYY-MM-DD hh:mm:ss.fffffffff` (UTC) a line, as seconds
/// since 1970.
fn read_datetimes(p: &Path, frames: usize) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
    let mut v = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        v.push(datetime_seconds(line).ok_or_else(|| Error::Parse {
            path: p.display().to_string(),
            line: i + 1,
            field: "timestamp".into(),
            reason: format!("`{line}` is not `YYYY-MM-DD hh:mm:ss.fff`"),
        })?);
    }
    if v.len() < frames {
        return Err(Error::InvalidInput(format!(
            "{}: {} timestamps for {frames} frames",
            p.display(),
            v.len()
        )));
    }
    Ok(v)
}

/// Seconds since 1970-01-01 of `YYYY-MM-DD hh:mm:ss[.fff]` (UTC).
fn datetime_seconds(s: &str) -> Option<f64> {
    let (date, time) = s.split_once(' ')?;
    let d: Vec<i64> = date
        .split('-')
        .map(|x| x.parse().ok())
        .collect::<Option<_>>()?;
    let (hms, frac) = time.split_once('.').unwrap_or((time, "0"));
    let t: Vec<i64> = hms
        .split(':')
        .map(|x| x.parse().ok())
        .collect::<Option<_>>()?;
    let (&[y, m, day], &[hh, mm, ss]) = (&d[..], &t[..]) else {
        return None;
    };
    if !(1..=12).contains(&m) || !(1..=31).contains(&day) || hh > 23 || mm > 59 || ss > 60 {
        return None;
    }
    let frac: f64 = format!("0.{frac}").parse().ok()?;
    // Days from the civil date (H. Hinnant's algorithm), proleptic Gregorian.
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some((days * 86_400 + hh * 3600 + mm * 60 + ss) as f64 + frac)
}

/// A times.txt: the first number of each non-empty line (s), at least `frames` of them.
pub fn read_times(p: &Path, frames: usize) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?;
    let v: Vec<f64> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            l.split_whitespace()
                .next()
                .unwrap_or("")
                .parse::<f64>()
                .map_err(|_| Error::Parse {
                    path: p.display().to_string(),
                    line: i + 1,
                    field: "time".into(),
                    reason: format!("`{}` is not a number", l.trim()),
                })
        })
        .collect::<Result<_>>()?;
    if v.len() < frames {
        return Err(Error::InvalidInput(format!(
            "{}: {} times for {frames} frames",
            p.display(),
            v.len()
        )));
    }
    Ok(v)
}

/// The images of a folder (PNG, PGM, JPEG, TIFF), sorted by name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let ext = p
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("")
                .to_ascii_lowercase();
            matches!(
                ext.as_str(),
                "png" | "pgm" | "ppm" | "pnm" | "jpg" | "jpeg" | "tif" | "tiff"
            )
        })
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(Error::InvalidInput(format!(
            "{}: no PNG/PGM/JPEG/TIFF images",
            dir.display()
        )));
    }
    Ok(v)
}

/// `(timestamp ns, image path)` of one ASL camera, sorted by time.
fn read_csv(dir: &Path) -> Result<Vec<(i64, PathBuf)>> {
    let csv = dir.join("data.csv");
    let text = std::fs::read_to_string(&csv).map_err(|e| Error::io(&csv, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut parts = line.split(',').map(str::trim);
        let (Some(t), Some(file)) = (parts.next(), parts.next()) else {
            return Err(parse_err(&csv, i + 1, "expected `timestamp, filename`"));
        };
        let t: i64 = t
            .parse()
            .map_err(|_| parse_err(&csv, i + 1, &format!("`{t}` is not a timestamp in ns")))?;
        rows.push((t, dir.join("data").join(file)));
    }
    if rows.is_empty() {
        return Err(Error::InvalidInput(format!("{}: no frames", csv.display())));
    }
    rows.sort_by_key(|r| r.0);
    Ok(rows)
}

fn parse_err(path: &Path, line: usize, reason: &str) -> Error {
    Error::Parse {
        path: path.display().to_string(),
        line,
        field: "data.csv".into(),
        reason: reason.into(),
    }
}

fn open_asl(root: &Path) -> Result<Opened> {
    let (c0, c1) = (root.join("cam0"), root.join("cam1"));
    if !c1.join("data.csv").is_file() {
        return Err(Error::InvalidInput(format!(
            "{}: an ASL folder needs cam1/data.csv beside cam0 for stereo",
            root.display()
        )));
    }
    let rig = load_asl_rig(&c0.join("sensor.yaml"), &c1.join("sensor.yaml"))?;
    let (left, right) = (read_csv(&c0)?, read_csv(&c1)?);
    timed_files("asl", Some(rig), root, &left, &right, ("cam0", "cam1"))
}

/// Pairs each left frame (`(stamp ns, item)`, sorted by stamp) with the nearest right frame
/// within `tol` ns (default: half the median left frame period; exact stamps always pair);
/// each right frame pairs at most once. Returns `(left stamp, left, right)` and the unpaired
/// frames as `name: stamp`.
fn pair_by_time<T: Clone>(
    left: &[(i64, T)],
    right: &[(i64, T)],
    tol: Option<i64>,
    names: (&str, &str),
) -> (Vec<(i64, T, T)>, Vec<String>) {
    let tol = tol.unwrap_or_else(|| {
        let mut gaps: Vec<i64> = left.windows(2).map(|w| w[1].0 - w[0].0).collect();
        gaps.sort_unstable();
        gaps.get(gaps.len() / 2).map_or(0, |g| g / 2)
    });
    let mut used = vec![false; right.len()];
    let (mut pairs, mut unpaired) = (Vec::new(), Vec::new());
    let mut j = 0;
    for (t, lp) in left {
        while j + 1 < right.len() && right[j + 1].0 <= *t {
            j += 1;
        }
        // The nearest of right[j] (at or before t) and right[j + 1] (after t).
        let best = [j, j + 1]
            .into_iter()
            .filter(|&k| k < right.len() && !used[k])
            .min_by_key(|&k| (right[k].0 - t).abs());
        match best {
            Some(k) if (right[k].0 - t).abs() <= tol => {
                used[k] = true;
                pairs.push((*t, lp.clone(), right[k].1.clone()));
            }
            _ => unpaired.push(format!("{}: {t}", names.0)),
        }
    }
    for (k, (t, _)) in right.iter().enumerate() {
        if !used[k] {
            unpaired.push(format!("{}: {t}", names.1));
        }
    }
    (pairs, unpaired)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(ts: &[i64]) -> Vec<(i64, PathBuf)> {
        ts.iter()
            .map(|&t| (t, PathBuf::from(format!("{t}.png"))))
            .collect()
    }

    #[test]
    fn kitti_raw_timestamps_are_seconds_since_1970() {
        // 2011-09-26 00:00 UTC is 1316995200 s (`date -u -d 2011-09-26 +%s`), day 15243.
        let t = datetime_seconds("2011-09-26 13:02:25.964389445").unwrap();
        assert!((t - (1_316_995_200.0 + 13.0 * 3600.0 + 2.0 * 60.0 + 25.964389445)).abs() < 1e-6);
        assert_eq!(datetime_seconds("1970-01-01 00:00:00"), Some(0.0));
        assert!(datetime_seconds("2011-13-26 13:02:25").is_none());
        assert!(datetime_seconds("yesterday").is_none());
    }

    #[test]
    fn pairs_by_nearest_stamp_within_half_a_period() {
        // 20 Hz: 50 ms apart; cam1 lags by 1 ms, misses one frame and has one extra.
        let ms = 1_000_000;
        let left = cam(&[0, 50 * ms, 100 * ms, 150 * ms]);
        let right = cam(&[ms, 51 * ms, 151 * ms, 180 * ms]);
        let (pairs, unpaired) = pair_by_time(&left, &right, None, ("cam0", "cam1"));
        let got: Vec<(String, String)> = pairs
            .iter()
            .map(|p| (p.1.display().to_string(), p.2.display().to_string()))
            .collect();
        assert_eq!(
            got,
            [
                ("0.png", "1000000.png"),
                ("50000000.png", "51000000.png"),
                ("150000000.png", "151000000.png")
            ]
            .map(|(a, b)| (a.to_string(), b.to_string()))
        );
        assert_eq!(unpaired, ["cam0: 100000000", "cam1: 180000000"]);
        assert_eq!(pairs[1].0, 50 * ms);
    }
}
