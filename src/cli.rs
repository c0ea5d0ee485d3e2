//! The `stereovo` command line: `run` over a recording, `demo` on the embedded synthetic
//! sequence, `eval` of a trajectory against ground truth. Lives in the library (behind the `cli`
//! feature) so that both the Rust binary and the Python wheel's `stereovo` entry point run it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};

use crate::calib::{load_rig, CalibFormat};
use crate::error::{Error, Result};
use crate::eval::{evaluate, evaluate_range};
use crate::image::load_gray;
use crate::pipeline::{StereoOdometry, TrackingStatus};
use crate::pose::Pose;
use crate::trajectory::{load_trajectory, save_trajectory, TrajectoryFormat, TrajectoryWriter};
use crate::Params;

#[derive(Parser, Debug)]
#[command(
    name = "stereovo",
    version,
    about = "Stereo visual odometry (Harris + NCC + QUEST, refined)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum Fmt {
    Kitti,
    Tum,
}

impl From<Fmt> for TrajectoryFormat {
    fn from(f: Fmt) -> Self {
        match f {
            Fmt::Kitti => TrajectoryFormat::Kitti,
            Fmt::Tum => TrajectoryFormat::Tum,
        }
    }
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum OnBadImage {
    /// Report the file and skip the frame.
    Skip,
    /// Report the file and stop the run (the trajectory so far is kept).
    Stop,
}

#[derive(clap::Args, Debug, Clone)]
struct Tuning {
    /// Largest disparity searched (px).
    #[arg(long)]
    max_disparity: Option<usize>,
    /// The paper's pure QUEST: re-detected features, no uncertainty weighting, no reprojection refinement.
    #[arg(long)]
    pure_quest: bool,
    /// RANSAC seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads (1 = single-threaded, 0 = all cores). Results do not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Re-detect and match every frame's features instead of tracking them (temporal.track).
    #[arg(long)]
    no_track: bool,
}

impl Tuning {
    fn apply(&self, mut p: Params) -> Params {
        if let Some(d) = self.max_disparity {
            p.stereo.max_disparity = Some(d);
        }
        if self.pure_quest {
            p = p.with_paper_quest();
        }
        if let Some(s) = self.seed {
            p.motion.seed = s;
        }
        if let Some(t) = self.threads {
            p.threads = t;
        }
        if self.no_track {
            p.temporal.track = false;
        }
        p
    }
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run visual odometry over two folders of rectified or raw stereo images.
    ///
    /// The Python package's `stereovo run` also takes --plot OUT.png (matplotlib, extra
    /// [plot]) and --rerun OUT.rrd (extra [rerun]).
    Run {
        /// Calibration: KITTI calib.txt (P0/P1, labelled or the two unlabelled lines), OpenCV
        /// stereo YAML (cv::stereoCalibrate), Kalibr camchain, a ROS camera_info (with
        /// --calib-right), or a stereovo rig file (.toml/.yaml).
        #[arg(long)]
        calib: PathBuf,
        /// Calibration format: kitti, toml, yaml, opencv, kalibr (default: detected).
        #[arg(long)]
        calib_format: Option<String>,
        /// The right camera's ROS camera_info file (--calib is then the left one).
        #[arg(long)]
        calib_right: Option<PathBuf>,
        /// TUM timestamps: a times.txt with one time (s) per frame.
        #[arg(long, conflicts_with_all = ["rate", "mtime"])]
        times: Option<PathBuf>,
        /// TUM timestamps from a frame rate (Hz): t = frame / rate.
        #[arg(long, conflicts_with = "mtime")]
        rate: Option<f64>,
        /// TUM timestamps from the left images' modification times.
        #[arg(long)]
        mtime: bool,
        /// Folder of left images (PNG/PGM, sorted by name).
        #[arg(long)]
        left: PathBuf,
        /// Folder of right images.
        #[arg(long)]
        right: PathBuf,
        /// Output trajectory (one line per input frame).
        #[arg(long)]
        out: PathBuf,
        /// Trajectory format: kitti (12 numbers a line) or tum (t tx ty tz qx qy qz qw).
        #[arg(long, value_enum, default_value_t = Fmt::Kitti)]
        format: Fmt,
        /// Per-frame log: CSV (frame, status, features, matches, inliers, rms_px, sigma_t,
        /// sigma_r_deg, ms), or JSON Lines when the path ends in .json/.jsonl.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Process at most this many frames.
        #[arg(long)]
        max_frames: Option<usize>,
        /// Continue an interrupted run from the partial trajectory next to --out.
        #[arg(long)]
        resume: bool,
        /// What to do with an image that cannot be read.
        #[arg(long, value_enum, default_value_t = OnBadImage::Skip)]
        on_bad_image: OnBadImage,
        /// No progress bar.
        #[arg(long, short)]
        quiet: bool,
        #[command(flatten)]
        tuning: Tuning,
    },
    /// Render the embedded synthetic sequence (the paper's rig), run it, print the error.
    Demo {
        /// Number of frames.
        #[arg(long, default_value_t = 16)]
        frames: usize,
        /// Also write the estimated trajectory.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Trajectory format: kitti or tum.
        #[arg(long, value_enum, default_value_t = Fmt::Kitti)]
        format: Fmt,
        /// Also write the ground truth.
        #[arg(long)]
        gt_out: Option<PathBuf>,
        #[command(flatten)]
        tuning: Tuning,
    },
    /// Draw a trajectory: provided by the Python package (`pip install stereovo-rs[plot]`).
    Plot {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        args: Vec<String>,
    },
    /// Evaluate an estimated trajectory against ground truth (KITTI or TUM files).
    Eval {
        /// Ground-truth trajectory (KITTI or TUM file).
        #[arg(long)]
        gt: PathBuf,
        /// Estimated trajectory (KITTI or TUM file), one pose per ground-truth frame.
        #[arg(long)]
        est: PathBuf,
        /// Evaluate from this frame on, both trajectories re-based there (a segment's own drift).
        #[arg(long, default_value_t = 0)]
        from: usize,
        /// Last frame evaluated (default: the last one both files have).
        #[arg(long)]
        to: Option<usize>,
    },
}

/// Runs the CLI with `args` (args[0] is the program name); returns the process exit code.
/// `println!` that reports a closed stdout (e.g. `stereovo eval ... | head`) as an error
/// instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($arg)*).map_err(|e| Error::io("<stdout>", e))?
    }};
}

pub fn main_with_args(args: Vec<String>) -> i32 {
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    match dispatch(cli.command) {
        Ok(()) => 0,
        // The reader of our output went away: nothing left to say, as for other Unix tools.
        Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::BrokenPipe => 0,
        Err(e) => {
            eprintln!("stereovo: error: {e}");
            1
        }
    }
}

fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let ext = p
                .extension()
                .and_then(|e| e.to_str())
                .unwrap_or("")
                .to_ascii_lowercase();
            matches!(ext.as_str(), "png" | "pgm" | "ppm" | "pnm")
        })
        .collect();
    v.sort();
    if v.is_empty() {
        return Err(Error::InvalidInput(format!(
            "{}: no PNG/PGM images",
            dir.display()
        )));
    }
    Ok(v)
}

/// One timestamp per frame: from times.txt, a rate, file modification times, or the index.
fn frame_times(
    images: &[PathBuf],
    times: Option<&Path>,
    rate: Option<f64>,
    mtime: bool,
) -> Result<Vec<f64>> {
    if let Some(p) = times {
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
        if v.len() < images.len() {
            return Err(Error::InvalidInput(format!(
                "{}: {} times for {} frames",
                p.display(),
                v.len(),
                images.len()
            )));
        }
        return Ok(v);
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

fn status_summary(statuses: &[TrackingStatus], unreadable: usize) -> String {
    let count = |s: TrackingStatus| statuses.iter().filter(|&&x| x == s).count();
    format!(
        "frames {}: ok {}, few_matches {}, degenerate {}, lost {}, unreadable {}",
        statuses.len(),
        count(TrackingStatus::Ok),
        count(TrackingStatus::FewMatches),
        count(TrackingStatus::Degenerate),
        count(TrackingStatus::Lost).saturating_sub(unreadable),
        unreadable
    )
}

fn dispatch(cmd: Command) -> Result<()> {
    match cmd {
        Command::Run {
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
        } => {
            let lefts = list_images(&left)?;
            let rights = list_images(&right)?;
            if lefts.len() != rights.len() {
                return Err(Error::InvalidInput(format!(
                    "{} left images but {} right images",
                    lefts.len(),
                    rights.len()
                )));
            }
            let n = max_frames.map_or(lefts.len(), |m| m.min(lefts.len()));
            let first = load_gray(&lefts[0])?;
            let fmt = calib_format
                .as_deref()
                .map(str::parse::<CalibFormat>)
                .transpose()?;
            let rig = match calib_right {
                Some(r) => crate::calib::load_ros_pair(&calib, &r)?,
                None => load_rig(&calib, fmt, Some((first.width(), first.height())))?,
            };
            let mut warnings: Vec<String> = Vec::new();
            if let Some(w) = crate::calib::principal_point_check(&rig)? {
                eprintln!("warning: {w}");
                warnings.push(w);
            }
            let stamps = frame_times(&lefts, times.as_deref(), rate, mtime)?;
            let params = tuning.apply(Params::default());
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
                            bar.suspend(|| {
                                eprintln!("frame {i}: unreadable, pose extrapolated: {e}")
                            });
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
        Command::Demo {
            frames,
            out,
            format,
            gt_out,
            tuning,
        } => {
            if frames < 2 {
                return Err(Error::param("frames", "need at least 2"));
            }
            let t0 = Instant::now();
            let seq = crate::synth::demo_sequence(frames);
            let t_render = t0.elapsed().as_secs_f64();
            let params = tuning.apply(Params::default());
            let mut vo = StereoOdometry::new(&seq.rig, &params)?;
            let t1 = Instant::now();
            for (l, r) in seq.left.iter().zip(&seq.right) {
                if let Some(e) = vo.process(&l.view()?, &r.view()?)? {
                    if !e.ok() {
                        say!("frame: {} ({})", e.status, e.reason);
                    }
                }
            }
            let t_vo = t1.elapsed().as_secs_f64();
            let ev = evaluate(&seq.poses, vo.trajectory())?;
            say!("stereovo demo: the paper's rig (f = 1828 px, 20 cm baseline, toed in) over a synthetic scene, units cm");
            say!(
                "rendered {frames} stereo pairs in {t_render:.1} s; odometry {:.1} ms/frame",
                1e3 * t_vo / frames as f64
            );
            say!("{}", status_summary(vo.statuses(), 0));
            say!("{ev}");
            if let Some(p) = out {
                save_trajectory(&p, vo.trajectory(), format.into(), None)?;
                say!("wrote {}", p.display());
            }
            if let Some(p) = gt_out {
                save_trajectory(&p, &seq.poses, format.into(), None)?;
                say!("wrote {}", p.display());
            }
            Ok(())
        }
        Command::Plot { .. } => Err(Error::InvalidInput(
            "plotting uses matplotlib and lives in the Python package: pip install 'stereovo-rs[plot]' and run its `stereovo plot`".into(),
        )),
        Command::Eval { gt, est, from, to } => {
            let (g, _) = load_trajectory(&gt)?;
            let (e, _) = load_trajectory(&est)?;
            let n = g.len().min(e.len());
            if g.len() != e.len() {
                eprintln!(
                    "note: comparing the first {n} poses ({} in ground truth, {} estimated)",
                    g.len(),
                    e.len()
                );
            }
            let last = to.unwrap_or(n.saturating_sub(1));
            if from == 0 && last + 1 == n {
                say!("{}", evaluate(&g[..n], &e[..n])?);
            } else {
                say!("{}", evaluate_range(&g[..n], &e[..n], from, last)?);
            }
            Ok(())
        }
    }
}

/// Per-frame CSV log, flushed per line.
struct TrajectoryLog {
    w: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
    /// JSON Lines (one object per frame) for a `.json`/`.jsonl` path, else CSV.
    json: bool,
}

impl TrajectoryLog {
    fn create(path: &Path, append: bool) -> Result<Self> {
        let w = crate::trajectory::open_line_file(path, append)?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        Ok(Self {
            w,
            path: path.to_path_buf(),
            json: ext == "json" || ext == "jsonl",
        })
    }
    fn line(&mut self, s: &str) -> Result<()> {
        use std::io::Write;
        writeln!(self.w, "{s}")
            .and_then(|_| self.w.flush())
            .map_err(|e| Error::io(&self.path, e))
    }
    fn header(&mut self) -> Result<()> {
        if self.json {
            return Ok(());
        }
        self.line("frame,status,features,matches,inliers,rms_px,sigma_t,sigma_r_deg,ms")
    }
    /// A frame whose image could not be read.
    fn unreadable(&mut self, i: usize) -> Result<()> {
        if self.json {
            self.line(&format!("{{\"frame\": {i}, \"status\": \"unreadable\"}}"))
        } else {
            self.line(&format!("{i},unreadable,,,,,,,"))
        }
    }
    fn row(&mut self, i: usize, e: Option<&crate::PoseEstimate>, ms: f64) -> Result<()> {
        // One-sigma sizes of the motion's covariance: translation (calibration units) and
        // rotation (deg), each the root of its block's trace.
        let (st, sr) = match e.and_then(|e| e.covariance) {
            Some(c) => {
                let t = (c[(0, 0)] + c[(1, 1)] + c[(2, 2)]).sqrt();
                let r = (c[(3, 3)] + c[(4, 4)] + c[(5, 5)]).sqrt().to_degrees();
                (format!("{t:.3e}"), format!("{r:.3e}"))
            }
            None if self.json => ("null".into(), "null".into()),
            None => (String::new(), String::new()),
        };
        let line = match (e, self.json) {
            (Some(e), false) => format!(
                "{i},{},{},{},{},{:.4},{st},{sr},{ms:.2}",
                e.status, e.num_features, e.num_matches, e.num_inliers, e.rms_error
            ),
            (None, false) => format!("{i},first,,,,,,,{ms:.2}"),
            (Some(e), true) => {
                let rms = if e.rms_error.is_finite() {
                    format!("{:.4}", e.rms_error)
                } else {
                    "null".into()
                };
                format!(
                    "{{\"frame\": {i}, \"status\": \"{}\", \"features\": {}, \"matches\": {}, \"inliers\": {}, \"rms_px\": {rms}, \"sigma_t\": {st}, \"sigma_r_deg\": {sr}, \"ms\": {ms:.2}, \"reason\": {:?}}}",
                    e.status, e.num_features, e.num_matches, e.num_inliers, e.reason
                )
            }
            (None, true) => format!("{{\"frame\": {i}, \"status\": \"first\", \"ms\": {ms:.2}}}"),
        };
        self.line(&line)
    }
}
