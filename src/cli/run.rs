//! `stereovo run`: visual odometry over a recording (`stereovo run SOURCE`, see
//! `crate::io::recording`) or two folders of stereo images, one trajectory line per input
//! frame, written as it goes (`OUT.partial`, renamed at the end) so that an interrupted run
//! keeps its poses and `--resume` continues it.
//!
//! What a run writes is checked before it starts: `--out` and `--log` are not folders, not
//! inputs of the run (an image, the calibration, the times, the ground truth, the parameters)
//! and not each other; `OUT.partial` is created exclusively and never through a symbolic link.
//! Beside it `OUT.partial.toml` records what the partial was made from (the source, the frame
//! count, the format, the calibration and the parameters), and `--resume` continues only a
//! partial that matches them, of whole lines, with at most as many poses as frames. An error
//! or Ctrl-C mid-run writes the poses still in the window out first, so `--resume` goes on
//! from there; Ctrl-C exits 130.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::log::TrajectoryLog;
use super::{status_summary, OnBadImage, RunArgs};
use crate::base::error::{Error, Result};
use crate::base::image::load_gray;
use crate::io::calib::{load_rig, CalibFormat};
use crate::io::output::{check_outputs, Input, Output};
use crate::io::recording::{
    open_recording_with, CalibOverride, ImageRef, Recording, RecordingOptions,
};
use crate::io::trajectory::{load_trajectory, TrajectoryFormat, TrajectoryWriter};
use crate::pipeline::StereoOdometry;

/// How a run ended, when it did not fail.
pub(super) enum RunEnd {
    /// Every frame processed, `--out` written.
    Done,
    /// Stopped by Ctrl-C after `frames` frames; the poses so far are in `partial`.
    Interrupted {
        /// Frames whose poses are in the partial file.
        frames: usize,
        /// The partial trajectory.
        partial: PathBuf,
    },
}

/// What a partial trajectory was made from (`OUT.partial.toml`): `--resume` continues only a
/// partial made from the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PartialInfo {
    /// The recording (or the left image folder), resolved.
    source: String,
    /// Frames the run was to process.
    frames: usize,
    /// `kitti` or `tum`.
    format: String,
    /// The calibration given with --calib, resolved ("" for the recording's own).
    calib: String,
    /// The parameters (threads left out: results do not depend on them).
    params: String,
}

impl PartialInfo {
    fn read(path: &Path) -> Result<Self> {
        let text = crate::base::file::read_text(path)?;
        toml::from_str(&text).map_err(|e| {
            Error::InvalidInput(format!(
                "{}: not a stereovo run's record ({}); it cannot be resumed",
                path.display(),
                e.message()
            ))
        })
    }

    fn write(&self, path: &Path) -> Result<()> {
        use std::io::Write as _;
        let text = toml::to_string(self)
            .map_err(|e| Error::InvalidInput(format!("cannot record the run: {e}")))?;
        let mut w = crate::io::output::create_new(path)?;
        w.write_all(
            format!(
                "# What {} was made from, for stereovo run --resume.\n{text}",
                {
                    path.file_stem()
                        .map_or_else(String::new, |s| s.to_string_lossy().into_owned())
                }
            )
            .as_bytes(),
        )
        .and_then(|_| w.flush())
        .map_err(|e| Error::io(path, e))
    }

    /// Why `self` (the file's) is not `now`'s run, when it is not.
    fn mismatch(&self, now: &PartialInfo) -> Option<String> {
        if self.format != now.format {
            return Some(format!(
                "it is in the {} format, this run writes {}",
                self.format, now.format
            ));
        }
        if self.source != now.source {
            return Some(format!(
                "it was made from {}, this run reads {}",
                self.source, now.source
            ));
        }
        if self.frames != now.frames {
            return Some(format!(
                "it was made from {} frames, this run has {}",
                self.frames, now.frames
            ));
        }
        if self.calib != now.calib {
            return Some("it was made with another calibration".into());
        }
        if self.params != now.params {
            return Some("it was made with other parameters".into());
        }
        None
    }
}

/// The path resolved, for the record; as given when it cannot be.
fn resolved(p: &Path) -> String {
    std::fs::canonicalize(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}

/// The poses of a partial file to resume from: whole lines only (an incomplete last line, the
/// write an interruption cut, is dropped from the file), in `format`.
fn read_partial(
    partial: &Path,
    format: TrajectoryFormat,
) -> Result<Vec<crate::geometry::pose::Pose>> {
    let meta = std::fs::symlink_metadata(partial).map_err(|e| Error::io(partial, e))?;
    if !meta.is_file() {
        return Err(Error::InvalidInput(format!(
            "{} is not a regular file (a symbolic link?): it is not resumed",
            partial.display()
        )));
    }
    let text = std::fs::read(partial).map_err(|e| Error::io(partial, e))?;
    if !text.is_empty() && !text.ends_with(b"\n") {
        let keep = text.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(partial)
            .map_err(|e| Error::io(partial, e))?;
        f.set_len(keep as u64).map_err(|e| Error::io(partial, e))?;
        eprintln!(
            "note: {}: its last line was incomplete (cut by the interruption) and is run again",
            partial.display()
        );
    }
    let (poses, stamps) = load_trajectory(partial)?;
    let is_tum = stamps.is_some();
    if !poses.is_empty() && is_tum != (format == TrajectoryFormat::Tum) {
        return Err(Error::InvalidInput(format!(
            "{} is a {} trajectory and this run writes {}: not resumed (give the same --format)",
            partial.display(),
            if is_tum { "TUM" } else { "KITTI" },
            if is_tum { "KITTI" } else { "TUM" }
        )));
    }
    Ok(poses)
}

pub(super) fn run(a: RunArgs, interrupted: &dyn Fn() -> bool) -> Result<RunEnd> {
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
        save_rig,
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
                calib: calib.clone().map(|path| CalibOverride {
                    path,
                    format: fmt,
                    right: calib_right.clone(),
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
            let rig = match &calib_right {
                Some(r) => crate::io::calib::load_ros_pair(&c, r)?,
                None => {
                    let first = load_gray(&lefts[0])?;
                    load_rig(&c, fmt, Some((first.width(), first.height())))?
                }
            };
            Recording::from_image_lists(rig, lefts, rights)?
        }
    };
    let n = max_frames.map_or(recording.pairs.len(), |m| m.min(recording.pairs.len()));
    let partial = partial_path(&out, ".partial");
    let info_path = partial_path(&out, ".partial.toml");
    // Every file this run writes, against every file it reads, before anything is written.
    let mut inputs: Vec<Input> = match &source {
        Some(src) => crate::io::recording::input_files(src, &recording)
            .into_iter()
            .map(|(what, p)| Input::new(what, p))
            .collect(),
        None => recording
            .pairs
            .iter()
            .flat_map(|p| [&p.left, &p.right])
            .filter_map(|r| match r {
                ImageRef::File(f) => Some(Input::new("an image", f)),
                _ => None,
            })
            .collect(),
    };
    for (what, p) in [
        ("the calibration", &calib),
        ("the right camera's calibration", &calib_right),
        ("the frame times", &times),
        ("the parameter file", &tuning.params),
    ] {
        if let Some(p) = p {
            inputs.push(Input::new(what, p));
        }
    }
    let mut outputs = vec![
        Output {
            flag: "--out",
            path: &out,
        },
        Output {
            flag: "--out's partial file",
            path: &partial,
        },
        Output {
            flag: "--out's run record",
            path: &info_path,
        },
    ];
    if let Some(l) = &log {
        outputs.push(Output {
            flag: "--log",
            path: l,
        });
    }
    if let Some(s) = &save_rig {
        outputs.push(Output {
            flag: "--save-rig",
            path: s,
        });
    }
    check_outputs(&outputs, &inputs)?;
    let rig = recording.rig;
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
    let tfmt: TrajectoryFormat = format.into();
    let mut record_params = params;
    record_params.threads = 0;
    let info = PartialInfo {
        source: match (&source, &left) {
            (Some(s), _) => resolved(s),
            (None, Some(l)) => resolved(l),
            (None, None) => String::new(),
        },
        frames: n,
        format: match tfmt {
            TrajectoryFormat::Kitti => "kitti".into(),
            TrajectoryFormat::Tum => "tum".into(),
        },
        calib: calib.as_deref().map(resolved).unwrap_or_default(),
        params: record_params.to_toml(),
    };
    let partial_exists = std::fs::symlink_metadata(&partial).is_ok();
    if !resume && (partial_exists || std::fs::symlink_metadata(&info_path).is_ok()) {
        return Err(Error::InvalidInput(format!(
            "{} exists: the poses of an interrupted run; --resume continues it, or remove it \
             (and {}) to start again",
            partial.display(),
            info_path.display()
        )));
    }
    // Resume: keep the poses already written, restart tracking on the last one's frame.
    let mut start = 0;
    if resume && partial_exists {
        let recorded = PartialInfo::read(&info_path).map_err(|e| match e {
            Error::Io { .. } => Error::InvalidInput(format!(
                "{} has no record of what it was made from ({}): it cannot be resumed safely; \
                 remove it to start again",
                partial.display(),
                info_path.display()
            )),
            e => e,
        })?;
        if let Some(why) = recorded.mismatch(&info) {
            return Err(Error::InvalidInput(format!(
                "{} is not this run's: {why}; not resumed (remove it to start again)",
                partial.display()
            )));
        }
        let done = read_partial(&partial, tfmt)?;
        if done.len() > n {
            return Err(Error::InvalidInput(format!(
                "{} holds {} poses, more than this run's {n} frames: not resumed",
                partial.display(),
                done.len()
            )));
        }
        if let Some(last) = done.last() {
            start = done.len() - 1;
            vo.resume_from(*last);
            eprintln!("resuming after {} frames", done.len());
        }
    }
    let mut writer = if resume && partial_exists {
        TrajectoryWriter::create(&partial, tfmt, start > 0)?
    } else {
        let w = TrajectoryWriter::create_new(&partial, tfmt)?;
        info.write(&info_path)?;
        w
    };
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
        if interrupted() {
            bar.abandon();
            write_final(&mut writer, &vo, own_stamps, &mut written, true)?;
            return Ok(RunEnd::Interrupted {
                frames: start + written,
                partial,
            });
        }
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
        let est = match l
            .view()
            .and_then(|lv| r.view().and_then(|rv| vo.process(&lv, &rv)))
        {
            Ok(e) => e,
            Err(e) => {
                bar.abandon();
                // The poses so far, the window's too, so that --resume goes on from there.
                write_final(&mut writer, &vo, own_stamps, &mut written, true)?;
                eprintln!(
                    "frame {i}: the poses of frames 0-{} are in {}; --resume continues after them",
                    (start + written).saturating_sub(1),
                    partial.display()
                );
                return Err(e);
            }
        };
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
    std::fs::remove_file(&info_path).map_err(|e| Error::io(&info_path, e))?;
    let secs = t_all.elapsed().as_secs_f64();
    eprintln!("{}", status_summary(vo.statuses(), skipped));
    eprintln!("{checks}");
    if let Some(est) = vo.calibration_estimate() {
        eprintln!("self-calibration: {}", est.summary());
        warnings.extend(est.warning());
    }
    if let Some(path) = &save_rig {
        use std::io::Write as _;
        let mut f = crate::io::output::open_output(path, false)?;
        f.write_all(crate::io::calib::rig_to_toml(&vo.refined_rig()).as_bytes())
            .and_then(|_| f.flush())
            .map_err(|e| Error::io(path, e))?;
        eprintln!("wrote the refined rig to {}", path.display());
    }
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    eprintln!(
        "wrote {} ({:.1} ms/frame)",
        out.display(),
        1e3 * secs / (n - start).max(1) as f64
    );
    Ok(RunEnd::Done)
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
        // The last frame's time must be a finite number too (1e-320 Hz is not).
        if !(r > 0.0 && r.is_finite() && (rec.pairs.len() as f64 / r).is_finite()) {
            return Err(Error::param(
                "rate",
                format!("must be a frame rate > 0 Hz giving finite times, got {r}"),
            ));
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

/// `out` with `suffix` appended to its name (`est.txt.partial`).
fn partial_path(out: &Path, suffix: &str) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}
