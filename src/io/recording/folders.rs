//! The recordings that are folders of images: KITTI odometry sequences, KITTI raw `_sync` and
//! `_extract` drives, EuRoC / TUM-VI ASL folders and plain image folders; their timestamps
//! (KITTI `times.txt` and `timestamps.txt`, ASL `data.csv`) and the pairing of two cameras by
//! time.

use std::path::{Path, PathBuf};

use super::{ImageRef, Opened, RecordedPair};
use crate::base::error::{Error, Result};
use crate::geometry::camera::StereoRig;
use crate::io::calib::kitti_raw::{parse_cam_to_cam, parse_cam_to_cam_raw};
use crate::io::calib::load_asl_rig;

pub(super) fn open_kitti(root: &Path, l: &str, r: &str) -> Result<Opened> {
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
pub(super) fn image_folders(root: &Path, l: &str, r: &str) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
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
pub(super) fn folder_recording(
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

/// A ground-truth file as `stereovo eval` reads it: EuRoC's
/// `state_groundtruth_estimate0/data.csv` ([`load_euroc_groundtruth`]: cam0's poses and their
/// times), else a KITTI (no times) or TUM trajectory file.
pub fn load_groundtruth(
    path: &Path,
) -> Result<(Vec<crate::geometry::pose::Pose>, Option<Vec<f64>>)> {
    let euroc = path.file_name().is_some_and(|f| f == "data.csv")
        && path
            .parent()
            .and_then(|p| p.file_name())
            .is_some_and(|f| f == "state_groundtruth_estimate0");
    if euroc {
        let (p, t) = load_euroc_groundtruth(path)?;
        return Ok((p, Some(t)));
    }
    crate::io::trajectory::load_trajectory(path)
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
    let text = crate::base::file::read_text(&sensor)?;
    let t_bs = crate::io::calib::parse_asl_camera(&text, &sensor.display().to_string())?.t_body_cam;
    let text = crate::base::file::read_text(csv)?;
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

pub(super) fn open_kitti_raw(drive: &Path, calib_given: bool) -> Result<Opened> {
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
pub(super) fn open_kitti_extract(drive: &Path, calib: Option<&Path>) -> Result<Opened> {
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
pub(super) fn timed_files(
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
pub(super) fn read_datetimes(p: &Path, frames: usize) -> Result<Vec<f64>> {
    let text = crate::base::file::read_text(p)?;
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
pub(super) fn datetime_seconds(s: &str) -> Option<f64> {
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
    let text = crate::base::file::read_text(p)?;
    let v: Vec<f64> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            l.split_whitespace()
                .next()
                .unwrap_or("")
                .parse::<f64>()
                .ok()
                .filter(|t| t.is_finite())
                .ok_or_else(|| Error::Parse {
                    path: p.display().to_string(),
                    line: i + 1,
                    field: "time".into(),
                    reason: format!("`{}` is not a finite number of seconds", l.trim()),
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
pub(super) fn read_csv(dir: &Path) -> Result<Vec<(i64, PathBuf)>> {
    let csv = dir.join("data.csv");
    let text = crate::base::file::read_text(&csv)?;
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

pub(super) fn parse_err(path: &Path, line: usize, reason: &str) -> Error {
    Error::Parse {
        path: path.display().to_string(),
        line,
        field: "data.csv".into(),
        reason: reason.into(),
    }
}

pub(super) fn open_asl(root: &Path) -> Result<Opened> {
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

/// The default pairing tolerance: half the median of the left frame gaps (0 without gaps,
/// so that only exact stamps pair).
pub(super) fn half_median_gap(mut gaps: Vec<i64>) -> i64 {
    gaps.sort_unstable();
    gaps.get(gaps.len() / 2).map_or(0, |g| g / 2)
}

/// Pairs each left frame (`(stamp ns, item)`, sorted by stamp) with the nearest right frame
/// within `tol` ns (default: half the median left frame period; exact stamps always pair);
/// each right frame pairs at most once. Returns `(left stamp, left, right)` and the unpaired
/// frames as `name: stamp`.
pub(super) fn pair_by_time<T: Clone>(
    left: &[(i64, T)],
    right: &[(i64, T)],
    tol: Option<i64>,
    names: (&str, &str),
) -> (Vec<(i64, T, T)>, Vec<String>) {
    let tol =
        tol.unwrap_or_else(|| half_median_gap(left.windows(2).map(|w| w[1].0 - w[0].0).collect()));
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
