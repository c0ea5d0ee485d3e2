//! `stereovo run`: visual odometry over a recording (`stereovo run SOURCE`, see
//! `crate::recording`) or two folders of stereo images, one trajectory line per input frame, written as it goes (`OUT.partial`, renamed at the end) so that an
//! interrupted run keeps its poses and `--resume` continues it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::log::TrajectoryLog;
use super::{status_summary, OnBadImage, RunArgs};
use crate::calib::{load_rig, CalibFormat};
use crate::error::{Error, Result};
use crate::image::load_gray;
use crate::pipeline::StereoOdometry;
use crate::pose::Pose;
use crate::trajectory::{load_trajectory, TrajectoryFormat, TrajectoryWriter};

pub(super) fn run(a: RunArgs) -> Result<()> {
    let RunArgs {
        source,
        calib,
        calib_format,
        calib_right,
        times,
        rate,
        mtime,
        left,
        right,
        out,
        format,
        log,
        max_frames,
        resume,
        on_bad_image,
        quiet,
        tuning,
    } = a;
    let mut warnings: Vec<String> = Vec::new();
    // A recording brings its images, times and calibration (--calib overrides the latter).
    let recording = source
        .as_deref()
        .map(crate::recording::open_recording)
        .transpose()?;
    let (lefts, rights, recorded_times) = match &recording {
        Some(r) => {
            if !r.unpaired.is_empty() {
                let w = format!(
                    "{} frames without a partner in the other camera were left out (first: {})",
                    r.unpaired.len(),
                    r.unpaired[0]
                );
                eprintln!("warning: {w}");
                warnings.push(w);
            }
            let l: Vec<PathBuf> = r.pairs.iter().map(|p| p.left.clone()).collect();
            let rr: Vec<PathBuf> = r.pairs.iter().map(|p| p.right.clone()).collect();
            let t: Vec<f64> = r.pairs.iter().map(|p| p.time).collect();
            (l, rr, Some(t))
        }
        None => {
            let need = |v: &Option<PathBuf>, flag: &str| {
                v.clone().ok_or_else(|| {
                    Error::InvalidInput(format!(
                        "give a recording (stereovo run SOURCE) or --calib, --left and --right                          ({flag} is missing)"
                    ))
                })
            };
            need(&calib, "--calib")?;
            (
                crate::recording::list_images(&need(&left, "--left")?)?,
                crate::recording::list_images(&need(&right, "--right")?)?,
                None,
            )
        }
    };
    if lefts.len() != rights.len() {
        return Err(Error::InvalidInput(format!(
            "{} left images but {} right images",
            lefts.len(),
            rights.len()
        )));
    }
    let n = max_frames.map_or(lefts.len(), |m| m.min(lefts.len()));
    let fmt = calib_format
        .as_deref()
        .map(str::parse::<CalibFormat>)
        .transpose()?;
    let rig = match (&calib, calib_right, &recording) {
        (Some(c), Some(r), _) => crate::calib::load_ros_pair(c, &r)?,
        (Some(c), None, _) => {
            let first = load_gray(&lefts[0])?;
            load_rig(c, fmt, Some((first.width(), first.height())))?
        }
        (None, _, Some(r)) => r.rig,
        (None, _, None) => missing_calib()?,
    };
    if let Some(w) = crate::calib::principal_point_check(&rig)? {
        eprintln!("warning: {w}");
        warnings.push(w);
    }
    let stamps = match recorded_times {
        Some(t) if times.is_none() && rate.is_none() && !mtime => t,
        _ => frame_times(&lefts, times.as_deref(), rate, mtime)?,
    };
    let params = tuning.params()?;
    let mut vo = StereoOdometry::new(&rig, &params)?;
    let partial = partial_path(&out);
    let tfmt: TrajectoryFormat = format.into();
    // Resume: keep the poses already written, restart tracking on the last one's frame.
    let mut start = 0;
    if resume && partial.exists() {
        let (done, _) = load_trajectory(&partial)?;
        if let Some(last) = done.last() {
            start = done.len() - 1;
            vo.resume_from(*last);
            eprintln!("resuming after {} frames", done.len());
        }
    }
    let mut writer = TrajectoryWriter::create(&partial, tfmt, start > 0)?;
    let mut log_w = match &log {
        Some(p) => {
            let mut w = TrajectoryLog::create(p, start > 0)?;
            if start == 0 {
                w.header()?;
            }
            Some(w)
        }
        None => None,
    };
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(n as u64)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} frames  {per_sec}  eta {eta}  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(start as u64);
    let mut skipped = 0;
    let mut checks = crate::pipeline::CheckCounts::default();
    let t_all = Instant::now();
    for i in start..n {
        let pair = load_gray(&lefts[i]).and_then(|l| load_gray(&rights[i]).map(|r| (l, r)));
        let (l, r) = match pair {
            Ok(p) => p,
            Err(e) => match on_bad_image {
                OnBadImage::Skip => {
                    // Always on stderr (not through the bar, which is hidden off a
                    // terminal and with -q).
                    bar.suspend(|| eprintln!("frame {i}: unreadable, pose extrapolated: {e}"));
                    // Line i of the trajectory stays frame i: the extrapolated pose.
                    vo.skip_frame();
                    let pose = *vo.trajectory().last().unwrap_or(&Pose::identity());
                    writer.write(&pose, stamps[i])?;
                    if let Some(w) = log_w.as_mut() {
                        w.unreadable(i)?;
                    }
                    skipped += 1;
                    bar.inc(1);
                    continue;
                }
                OnBadImage::Stop => {
                    bar.abandon();
                    return Err(Error::InvalidInput(format!(
                        "frame {i}: {e}; trajectory so far in {}",
                        partial.display()
                    )));
                }
            },
        };
        let t0 = Instant::now();
        let had_health = vo.calibration_health().is_some();
        let est = vo.process(&l.view()?, &r.view()?)?;
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        if !had_health {
            if let Some(w) = vo.calibration_health().and_then(|h| h.warning.clone()) {
                bar.suspend(|| eprintln!("warning: {w}"));
                warnings.push(w);
            }
        }
        let pose = *vo.trajectory().last().unwrap_or(&Pose::identity());
        // On resume the restart frame's pose is already in the file.
        if !(i == start && start > 0) {
            writer.write(&pose, stamps[i])?;
            if let Some(w) = log_w.as_mut() {
                w.row(i, est.as_ref(), ms)?;
            }
        }
        if let Some(e) = &est {
            checks.add(&e.check);
            if !e.ok() && !quiet {
                bar.suspend(|| eprintln!("frame {i}: {} ({})", e.status, e.reason));
            }
            bar.set_message(format!("{} inliers", e.num_inliers));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    drop(writer);
    std::fs::rename(&partial, &out).map_err(|e| Error::io(&out, e))?;
    let secs = t_all.elapsed().as_secs_f64();
    eprintln!("{}", status_summary(vo.statuses(), skipped));
    eprintln!("{checks}");
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "wrote {} ({:.1} ms/frame)",
        out.display(),
        1e3 * secs / (n - start).max(1) as f64
    );
    Ok(())
}

/// No recording and no --calib (checked earlier; kept as an error, not a panic).
fn missing_calib() -> Result<crate::camera::StereoRig> {
    Err(Error::InvalidInput("no calibration: give --calib".into()))
}

/// One timestamp per frame: from times.txt, a rate, file modification times, or the index.
fn frame_times(
    images: &[PathBuf],
    times: Option<&Path>,
    rate: Option<f64>,
    mtime: bool,
) -> Result<Vec<f64>> {
    if let Some(p) = times {
        return crate::recording::read_times(p, images.len());
    }
    if let Some(r) = rate {
        if !(r > 0.0 && r.is_finite()) {
            return Err(Error::param("rate", format!("must be > 0, got {r}")));
        }
        return Ok((0..images.len()).map(|i| i as f64 / r).collect());
    }
    if mtime {
        return images
            .iter()
            .map(|p| {
                let m = std::fs::metadata(p)
                    .and_then(|m| m.modified())
                    .map_err(|e| Error::io(p, e))?;
                Ok(m.duration_since(std::time::UNIX_EPOCH)
                    .map_or(0.0, |d| d.as_secs_f64()))
            })
            .collect();
    }
    Ok((0..images.len()).map(|i| i as f64).collect())
}

fn partial_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}
