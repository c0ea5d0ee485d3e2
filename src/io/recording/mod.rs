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
//! Live ROS 2 topics are read message by message ([`live`]) with the bag reader's decoders.
//!
//! A recording lists its pairs; [`Recording::read_pairs`] decodes them in order (a bag on a
//! second thread, which walks it once).

#[cfg(feature = "bags")]
mod bag;
mod folders;
#[cfg(feature = "bags")]
pub mod live;

use std::path::{Path, PathBuf};
#[cfg(feature = "bags")]
use std::sync::Arc;

use crate::base::error::{Error, Result};
use crate::base::image::{load_gray, GrayImage};
use crate::geometry::camera::StereoRig;
#[cfg(feature = "bags")]
use folders::pair_by_time;
use folders::{folder_recording, open_asl, open_kitti, open_kitti_raw};
pub use folders::{list_images, load_euroc_groundtruth, load_groundtruth, read_times};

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

/// The files a recording at `source` is read from, as far as a run could overwrite them: its
/// images, the bag (or every file of a bag folder), and the calibration, time and ground-truth
/// files of its layout (`calib.txt`, `times.txt`, `poses.txt`, KITTI raw's
/// `../calib_cam_to_cam.txt` and `timestamps.txt`, an ASL folder's `data.csv` and
/// `sensor.yaml` files). Each with what it is, for an error that names it.
pub fn input_files(source: &Path, rec: &Recording) -> Vec<(&'static str, PathBuf)> {
    let mut v: Vec<(&'static str, PathBuf)> = Vec::new();
    if source.is_file() {
        v.push(("the recording", source.to_path_buf()));
    } else if source.join("metadata.yaml").is_file() {
        if let Ok(rd) = std::fs::read_dir(source) {
            v.extend(rd.flatten().map(|e| ("a file of the bag", e.path())));
        }
    }
    for (what, rel) in [
        ("the calibration", "calib.txt"),
        ("the calibration", "../calib_cam_to_cam.txt"),
        ("the frame times", "times.txt"),
        ("the ground truth", "poses.txt"),
        ("the frame times", "image_00/timestamps.txt"),
        ("the frame times", "image_01/timestamps.txt"),
    ] {
        v.push((what, source.join(rel)));
    }
    for root in [source.join("mav0"), source.to_path_buf()] {
        if let Ok(rd) = std::fs::read_dir(&root) {
            for e in rd.flatten() {
                v.push(("an ASL data.csv", e.path().join("data.csv")));
                v.push(("an ASL sensor.yaml", e.path().join("sensor.yaml")));
            }
        }
    }
    for p in &rec.pairs {
        for r in [&p.left, &p.right] {
            if let ImageRef::File(f) = r {
                v.push(("an image", f.clone()));
            }
        }
    }
    v.retain(|(_, p)| p.exists());
    v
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

#[cfg(test)]
mod tests {
    use super::folders::*;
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
