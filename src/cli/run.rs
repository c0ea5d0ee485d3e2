//! `stereovo run`: visual odometry over a recording (`stereovo run SOURCE`, see
//! `crate::recording`) or two folders of stereo images, one trajectory line per input frame, written as it goes (`OUT.partial`, renamed at the end) so that an
//! interrupted run keeps its poses and `--resume` continues it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::log::TrajectoryLog;
use super::{status_summary, OnBadImage, RunArgs};
use crate::base::error::{Error, Result};
use crate::base::image::load_gray;
use crate::io::calib::{load_rig, CalibFormat};
use crate::io::recording::{
    open_recording_with, CalibOverride, ImageRef, Recording, RecordingOptions,
};
use crate::io::trajectory::{load_trajectory, TrajectoryFormat, TrajectoryWriter};
use crate::pipeline::StereoOdometry;

pub(super) fn run(a: RunArgs) -> Result<()> {
    let RunArgs {
        source,
        left_topic,
        right_topic,
        max_stamp_diff,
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
    let fmt = calib_format
        .as_deref()
        .map(str::parse::<CalibFormat>)
        .transpose()?;
    // A recording brings its images, times and calibration (--calib overrides the latter);
    // two folders of images are a recording of their own, timed by the frame index.
    let recording = match &source {
        Some(src) => {
            let opts = RecordingOptions {
                left_topic,
                right_topic,
                max_stamp_diff,
                calib: calib.map(|path| CalibOverride {
                    path,
                    format: fmt,
                    right: calib_right,
                }),
            };
            let r = open_recording_with(src, &opts)?;
            if !r.unpaired.is_empty() {
                let w = format!(
                    "{} frames without a partner in the other camera were left out (first: {})",
                    r.unpaired.len(),
                    r.unpaired[0]
                );
                eprintln!("warning: {w}");
                warnings.push(w);
            }
            r
        }
        None => {
            let need = |v: &Option<PathBuf>, flag: &str| {
                v.clone().ok_or_else(|| {
                    Error::InvalidInput(format!(
                        "give a recording (stereovo run SOURCE) or --calib, --left and --right \
                         ({flag} is missing)"
                    ))
                })
            };
            let c = need(&calib, "--calib")?;
            let lefts = crate::io::recording::list_images(&need(&left, "--left")?)?;
            let rights = crate::io::recording::list_images(&need(&right, "--right")?)?;
            let rig = match calib_right {
                Some(r) => crate::io::calib::load_ros_pair(&c, &r)?,
                None => {
                    let first = load_gray(&lefts[0])?;
                    load_rig(&c, fmt, Some((first.width(), first.height())))?
                }
            };
            Recording::from_image_lists(rig, lefts, rights)?
        }
    };
    let rig = recording.rig;
    let n = max_frames.map_or(recording.pairs.len(), |m| m.min(recording.pairs.len()));
    if let Some(w) = crate::io::calib::principal_point_check(&rig)? {
        eprintln!("warning: {w}");
        warnings.push(w);
    }
    let stamps = if times.is_none() && rate.is_none() && !mtime && source.is_some() {
        recording.pairs.iter().map(|p| p.time).collect()
    } else {
        frame_times(&recording, times.as_deref(), rate, mtime)?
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
    // Poses of vo's trajectory written so far: a line is written once its frame is final (it
    // has left the window), so that the partial file never holds a pose that will change
    // and --resume restarts from a settled one. On resume the restart frame's line (index
    // 0) is already in the file.
    let mut written = usize::from(start > 0);
    let own_stamps = stamps.get(start..).unwrap_or(&[]);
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
    let mut reader = recording.read_pairs(start);
    for (i, _) in stamps.iter().enumerate().take(n).skip(start) {
        let pair = reader
            .next()
            .unwrap_or_else(|| Err(Error::InvalidInput(format!("pair {i} could not be read"))));
        let (l, r) = match pair {
            Ok(p) => p,
            Err(e) => match on_bad_image {
                OnBadImage::Skip => {
                    // Always on stderr (not through the bar, which is hidden off a
                    // terminal and with -q).
                    bar.suspend(|| eprintln!("frame {i}: unreadable, pose extrapolated: {e}"));
                    // Line i of the trajectory stays frame i: the extrapolated pose.
                    vo.skip_frame();
                    write_final(&mut writer, &vo, own_stamps, &mut written, false)?;
                    if let Some(w) = log_w.as_mut() {
                        w.unreadable(i)?;
                    }
                    skipped += 1;
                    bar.inc(1);
                    continue;
                }
                OnBadImage::Stop => {
                    bar.abandon();
                    // The run ends here: the poses still in the window are as good as they
                    // will get.
                    write_final(&mut writer, &vo, own_stamps, &mut written, true)?;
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
        write_final(&mut writer, &vo, own_stamps, &mut written, false)?;
        // On resume the restart frame's row is already in the log.
        if !(i == start && start > 0) {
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
    // The frames still in the window, as refined when the input ended.
    write_final(&mut writer, &vo, own_stamps, &mut written, true)?;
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

/// One timestamp per frame: from times.txt, a rate, file modification times, or the index.
fn frame_times(
    rec: &Recording,
    times: Option<&Path>,
    rate: Option<f64>,
    mtime: bool,
) -> Result<Vec<f64>> {
    let images: Vec<&PathBuf> = rec
        .pairs
        .iter()
        .filter_map(|p| match &p.left {
            ImageRef::File(f) => Some(f),
            _ => None,
        })
        .collect();
    if mtime && images.len() != rec.pairs.len() {
        return Err(Error::InvalidInput(
            "--mtime needs image files; a bag's messages carry their own stamps".into(),
        ));
    }
    if let Some(p) = times {
        return crate::io::recording::read_times(p, rec.pairs.len());
    }
    if let Some(r) = rate {
        if !(r > 0.0 && r.is_finite()) {
            return Err(Error::param("rate", format!("must be > 0, got {r}")));
        }
        return Ok((0..rec.pairs.len()).map(|i| i as f64 / r).collect());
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
    Ok((0..rec.pairs.len()).map(|i| i as f64).collect())
}

/// Writes the poses of `vo`'s trajectory from `*written` up to its final frames (all of them
/// when `all`), `stamps[k]` being the stamp of trajectory index k.
fn write_final(
    writer: &mut TrajectoryWriter,
    vo: &StereoOdometry,
    stamps: &[f64],
    written: &mut usize,
    all: bool,
) -> Result<()> {
    let traj = vo.trajectory();
    let upto = if all {
        traj.len()
    } else {
        vo.final_frames().min(traj.len())
    };
    while *written < upto {
        let k = *written;
        writer.write(&traj[k], stamps.get(k).copied().unwrap_or(k as f64))?;
        *written += 1;
    }
    Ok(())
}

fn partial_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".partial");
    PathBuf::from(s)
}
