//! The `stereovo` command line: `run` over a recording, `demo` on the embedded synthetic
//! sequence, `eval` of a trajectory against ground truth. Lives in the library (behind the `cli`
//! feature) so that both the Rust binary and the Python wheel's `stereovo` entry point run it.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, Subcommand, ValueEnum};

use crate::base::error::{Error, Result};
use crate::geometry::pose::Pose;
use crate::io::eval::{evaluate, evaluate_range};
use crate::io::trajectory::{load_trajectory, save_trajectory, TrajectoryFormat};
use crate::pipeline::{StereoOdometry, TrackingStatus};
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
pub(crate) enum Fmt {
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
pub(crate) enum OnBadImage {
    /// Report the file and skip the frame.
    Skip,
    /// Report the file and stop the run (the trajectory so far is kept).
    Stop,
}

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct Tuning {
    /// Parameters from a TOML file (`stereovo params` prints one to start from); the flags
    /// below override it.
    #[arg(long, value_name = "FILE.toml")]
    params: Option<PathBuf>,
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
    /// Frame-to-frame odometry alone, without the sliding window (window.size = 0).
    #[arg(long)]
    no_window: bool,
    /// Take the calibration as exact: no self-calibration of the disparity offset
    /// (selfcal.enabled = false).
    #[arg(long)]
    no_selfcal: bool,
}

impl Tuning {
    /// The `--params` file's parameters (or the defaults) with the flags applied over them.
    fn params(&self) -> Result<Params> {
        let base = match &self.params {
            Some(path) => Params::from_file(path)?,
            None => Params::default(),
        };
        let p = self.apply(base);
        p.validate()?;
        Ok(p)
    }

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
        if self.no_window {
            p.window.size = 0;
        }
        if self.no_selfcal {
            p.selfcal.enabled = false;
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
    Run(Box<RunArgs>),
    /// Render the embedded synthetic sequence (the paper's rig), run it, print the error.
    Demo(DemoArgs),
    /// Draw a trajectory: provided by the Python package (`pip install stereovo-rs[plot]`).
    Plot {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        args: Vec<String>,
    },
    /// Many recordings into one folder with a summary, on a local pool or on Ray: provided by
    /// the Python package (`stereovo batch`, `pip install stereovo-rs[ray]` for Ray).
    Batch {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        args: Vec<String>,
    },
    /// Evaluate an estimated trajectory against ground truth (KITTI or TUM files).
    Eval(EvalArgs),
    /// Print parameters as commented TOML, for a --params file: the defaults, or a preset.
    Params(ParamsArgs),
}

#[derive(clap::Args, Debug)]
pub(crate) struct RunArgs {
    /// A recording with its own images, times and calibration: an EuRoC/TUM-VI ASL folder
    /// (`mav0/` or its parent), a KITTI odometry sequence folder (calib.txt, image_0/ and
    /// image_1/ or image_l/ and image_r/, optional times.txt), a KITTI raw `_sync` or `_extract`
    /// drive (image_00/, image_01/, calibrated by ../calib_cam_to_cam.txt), a ROS 1 .bag, a ROS 2
    /// bag folder (metadata.yaml; sqlite3 or MCAP) or a .mcap file (calibrated by the
    /// CameraInfo beside the image topics, or --calib). Without it, give --calib, --left and
    /// --right.
    source: Option<PathBuf>,
    /// A bag's left image topic (default: the bag's one pair of left/right image topics).
    #[arg(long, requires = "source")]
    left_topic: Option<String>,
    /// A bag's right image topic (default: the left topic with left→right, cam0→cam1, …).
    #[arg(long, requires = "source")]
    right_topic: Option<String>,
    /// Largest left-right header stamp difference that pairs two messages (s; default: half
    /// the median left frame period).
    #[arg(long, requires = "source")]
    max_stamp_diff: Option<f64>,
    /// Calibration: KITTI calib.txt (P0/P1, labelled or the two unlabelled lines), OpenCV
    /// stereo YAML (cv::stereoCalibrate), Kalibr camchain, a ROS camera_info (with
    /// --calib-right), or a stereovo rig file (.toml/.yaml).
    #[arg(long)]
    calib: Option<PathBuf>,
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
    /// Folder of left images (PNG, PGM, JPEG or TIFF, 8 or 16 bit; sorted by name).
    #[arg(long)]
    left: Option<PathBuf>,
    /// Folder of right images.
    #[arg(long)]
    right: Option<PathBuf>,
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
    /// Write the rig as the self-calibration refined it (a stereovo rig file, the format
    /// --calib reads), for a later run with --no-selfcal.
    #[arg(long, value_name = "RIG.toml")]
    save_rig: Option<PathBuf>,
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
}

#[derive(clap::Args, Debug)]
pub(crate) struct DemoArgs {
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
}

#[derive(clap::Args, Debug)]
pub(crate) struct EvalArgs {
    /// Ground-truth trajectory: a KITTI or TUM file, or EuRoC's
    /// mav0/state_groundtruth_estimate0/data.csv (converted to cam0 through its T_BS).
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
    /// When both files are TUM (timestamped): the largest difference (s) at which an estimate
    /// and a ground-truth pose are associated, as evo's `associate`.
    #[arg(long, default_value_t = 0.01)]
    max_diff: f64,
}

#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum Preset {
    /// `Params::default()`: pixel ranges derived from the rig.
    Default,
    /// The paper's rig with its derived pixel ranges written out (`configs/paper_rig.toml`).
    PaperRig,
    /// The paper's pure QUEST (`--pure-quest`).
    PaperQuest,
}

#[derive(clap::Args, Debug)]
pub(crate) struct ParamsArgs {
    /// Which parameters to print.
    #[arg(long, value_enum, default_value_t = Preset::Default)]
    preset: Preset,
    /// Write them to this file instead of stdout.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `println!` that reports a closed stdout (e.g. `stereovo eval ... | head`) as an error
/// instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        writeln!(std::io::stdout(), $($arg)*).map_err(|e| Error::io("<stdout>", e))?
    }};
}

mod log;
mod run;

/// Runs the CLI with `args` (`args[0]` is the program name); returns the process exit code.
/// Ctrl-C (SIGINT) stops a `run` between two frames: its poses so far stay in the partial
/// file and the code is 130; a second Ctrl-C ends the process at once.
pub fn main_with_args(args: Vec<String>) -> i32 {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    #[cfg(unix)]
    {
        use signal_hook::consts::SIGINT;
        // The second Ctrl-C exits at once (the first set the flag); then the flag.
        let _ = signal_hook::flag::register_conditional_shutdown(SIGINT, 130, flag.clone());
        let _ = signal_hook::flag::register(SIGINT, flag.clone());
    }
    main_with_interrupt(args, &|| flag.load(std::sync::atomic::Ordering::Relaxed))
}

/// [`main_with_args`] with the caller's test for an interruption, asked between frames (the
/// Python wheel's `stereovo` asks the interpreter for a pending KeyboardInterrupt).
pub fn main_with_interrupt(args: Vec<String>, interrupted: &dyn Fn() -> bool) -> i32 {
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    match dispatch(cli.command, interrupted) {
        Ok(()) => 0,
        Err(Stop::Interrupted { frames, partial }) => {
            eprintln!(
                "stereovo: interrupted: the poses of {frames} frames are in {}; the same \
                 command with --resume continues the run",
                partial.display()
            );
            130
        }
        // The reader of our output went away: nothing left to say, as for other Unix tools.
        Err(Stop::Failed(Error::Io { source, .. }))
            if source.kind() == std::io::ErrorKind::BrokenPipe =>
        {
            0
        }
        Err(Stop::Failed(e)) => {
            eprintln!("stereovo: error: {e}");
            1
        }
    }
}

/// Why a command stopped before its end.
enum Stop {
    Failed(Error),
    Interrupted { frames: usize, partial: PathBuf },
}

impl From<Error> for Stop {
    fn from(e: Error) -> Self {
        Stop::Failed(e)
    }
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

fn dispatch(cmd: Command, interrupted: &dyn Fn() -> bool) -> std::result::Result<(), Stop> {
    match cmd {
        Command::Run(a) => match run::run(*a, interrupted)? {
            run::RunEnd::Done => Ok(()),
            run::RunEnd::Interrupted { frames, partial } => {
                Err(Stop::Interrupted { frames, partial })
            }
        },
        Command::Demo(a) => Ok(demo(a)?),
        Command::Eval(a) => Ok(eval(a)?),
        Command::Params(a) => Ok(params(a)?),
        Command::Batch { .. } => Err(Error::InvalidInput(
            "batches run through the Python package (processes, or Ray with the [ray] extra): pip install stereovo-rs and run its `stereovo batch`".into(),
        ).into()),
        Command::Plot { .. } => Err(Error::InvalidInput(
            "plotting uses matplotlib and lives in the Python package: pip install 'stereovo-rs[plot]' and run its `stereovo plot`".into(),
        ).into()),
    }
}

fn demo(a: DemoArgs) -> Result<()> {
    let DemoArgs {
        frames,
        out,
        format,
        gt_out,
        tuning,
    } = a;
    if frames < 2 {
        return Err(Error::param("frames", "need at least 2"));
    }
    let t0 = Instant::now();
    let seq = crate::synth::demo_sequence(frames);
    let t_render = t0.elapsed().as_secs_f64();
    let params = tuning.params()?;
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

fn eval(a: EvalArgs) -> Result<()> {
    let EvalArgs {
        gt,
        est,
        from,
        to,
        max_diff,
    } = a;
    let (g, gt_times) = crate::io::recording::load_groundtruth(&gt)?;
    let (e, est_times) = load_trajectory(&est)?;
    if let (Some(gt_t), Some(est_t)) = (gt_times, est_times) {
        // Both timestamped: associate by time, then re-base both on the first matched pose
        // (a TUM ground truth is usually in a world frame, the estimate in camera 0's).
        let pairs = crate::io::eval::associate(&gt_t, &est_t, max_diff);
        say!(
            "associated {} poses by timestamp within {max_diff} s ({} in ground truth, {} estimated)",
            pairs.len(),
            g.len(),
            e.len()
        );
        let gs: Vec<Pose> = pairs.iter().map(|p| g[p.0]).collect();
        let es: Vec<Pose> = pairs.iter().map(|p| e[p.1]).collect();
        let n = gs.len();
        if n < 2 {
            return Err(Error::InvalidInput(format!(
                "only {n} poses associate within {max_diff} s: are both files on the same clock? (--max-diff)"
            )));
        }
        let last = to.unwrap_or(n - 1).min(n - 1);
        say!("{}", evaluate_range(&gs, &es, from, last)?);
        return Ok(());
    }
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

fn params(a: ParamsArgs) -> Result<()> {
    let p = match a.preset {
        Preset::Default => Params::default(),
        Preset::PaperRig => Params::paper_rig(),
        Preset::PaperQuest => Params::paper_quest(),
    };
    let text = p.to_toml();
    match a.out {
        Some(path) => {
            // Never through a link, never into a folder, device or pipe.
            use std::io::Write as _;
            let mut f = crate::io::output::open_output(&path, false)?;
            f.write_all(text.as_bytes())
                .and_then(|_| f.flush())
                .map_err(|e| Error::io(&path, e))?;
            eprintln!("wrote {}", path.display());
        }
        None => {
            use std::io::Write as _;
            std::io::stdout()
                .write_all(text.as_bytes())
                .map_err(|e| Error::io("<stdout>", e))?
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tuning flags land on the parameters they name, over the defaults.
    #[test]
    fn tuning_flags_override_the_defaults() {
        let cli = Cli::try_parse_from(["stereovo", "demo", "--no-window", "--no-track"]);
        let Ok(Cli {
            command: Command::Demo(d),
        }) = cli
        else {
            panic!("{cli:?}");
        };
        let p = d.tuning.params().unwrap();
        assert_eq!(p.window.size, 0);
        assert!(!p.temporal.track);
        assert_ne!(
            Params::default().window.size,
            0,
            "the window is on by default"
        );
    }
}
