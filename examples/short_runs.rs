//! Short sequences from a cold start, the sliding window on against off: a long rendered
//! drive (`stereovo::synth::drives`) cut into runs of `--length` frames, each started afresh
//! at its first frame, once with the defaults (the window on) and once frame to frame
//! (`window.size = 0`), fed the same frames in turn. Per run: the final drift (% of the run's
//! path), the final rotation error and the frames not `ok` of both; then the mean and median
//! over the runs and how many runs each estimator wins. One short sequence's final drift is a
//! few hundredths of a percent either way, mostly chance; over many runs it is a distribution.
//!
//! `cargo run --release --example short_runs -- [car|rover] [--length N] [--runs N]
//! [--stride N] [--cache DIR] [--told-cx PX] [--threads N] [--quiet] [--steps R]`
//! (`--told-cx`: both estimators told the right principal point PX off, the images keep the
//! true rig; `--stride`: frames from
//! one run's start to the next's, default the length; `--cache`: the drive's frames as PNGs,
//! as `long_drive` writes them; `--steps R` prints run R's step length errors and position
//! errors to stderr).

mod common;

use stereovo::io::eval::evaluate;
use stereovo::synth::drives::{car_drive, rover_drive};
use stereovo::{Params, Pose, Result, StereoOdometry};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// One estimator's result on one run.
#[derive(Clone, Copy)]
struct Outcome {
    drift: f64,
    rotation: f64,
    not_ok: usize,
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let which = if args.iter().any(|a| a == "rover") {
        "rover"
    } else {
        "car"
    };
    let length: usize = common::parsed(&args, "--length").unwrap_or(20).max(2);
    let runs: usize = common::parsed(&args, "--runs").unwrap_or(10).max(1);
    let stride: usize = common::parsed(&args, "--stride").unwrap_or(length).max(1);
    let threads: usize = common::parsed(&args, "--threads").unwrap_or(1);
    let steps: Option<usize> = common::parsed(&args, "--steps");
    let quiet = args.iter().any(|a| a == "--quiet");
    let cache = common::flag(&args, "--cache");
    let frames = (runs - 1) * stride + length;
    let drive = if which == "rover" {
        rover_drive(frames)
    } else {
        car_drive(frames)
    };
    let mut rig = drive.rig;
    if let Some(px) = common::parsed::<f64>(&args, "--told-cx") {
        rig.right.cx += px;
    }
    let mut on = Params::default();
    on.threads = threads;
    let mut off = on;
    off.window.size = 0;
    let mut results: Vec<[Outcome; 2]> = Vec::new();
    if !quiet {
        println!("| run | frames | window: drift, final rotation | frame to frame: drift, final rotation |");
        println!("| --- | --- | --- | --- |");
    }
    for r in 0..runs {
        let s = r * stride;
        if s + length > drive.len() {
            break;
        }
        let mut vos = [
            StereoOdometry::new(&rig, &on)?,
            StereoOdometry::new(&rig, &off)?,
        ];
        let mut not_ok = [0usize; 2];
        for i in s..s + length {
            let Some((l, rt)) = common::drive_frame(&drive, which, cache.as_deref(), i)? else {
                break;
            };
            for (k, vo) in vos.iter_mut().enumerate() {
                if let Some(e) = vo.process(&l.view()?, &rt.view()?)? {
                    not_ok[k] += usize::from(!e.ok());
                }
            }
        }
        // The ground truth from the run's first frame.
        let p0 = drive.poses[s].0.inverse();
        let gt: Vec<Pose> = drive.poses[s..s + length]
            .iter()
            .map(|p| Pose(p0 * p.0))
            .collect();
        if steps == Some(r) {
            for i in 1..length {
                let g = gt[i - 1].0.inverse() * gt[i].0;
                let mut line = format!("{:4}", s + i);
                for vo in &vos {
                    let t = vo.trajectory();
                    let e = t[i - 1].0.inverse() * t[i].0;
                    let dl =
                        100.0 * (e.translation.vector.norm() / g.translation.vector.norm() - 1.0);
                    let pe = t[i].0.translation.vector - gt[i].0.translation.vector;
                    line += &format!(
                        " | step {dl:+.3} %, position error {:+.4} {:+.4} {:+.4}",
                        pe.x, pe.y, pe.z
                    );
                }
                eprintln!("{line}");
            }
        }
        let mut out = [Outcome {
            drift: 0.0,
            rotation: 0.0,
            not_ok: 0,
        }; 2];
        for (k, vo) in vos.iter().enumerate() {
            let ev = evaluate(&gt, vo.trajectory())?;
            out[k] = Outcome {
                drift: ev.final_drift_percent,
                rotation: ev.final_rotation_error_deg,
                not_ok: not_ok[k],
            };
        }
        if !quiet {
            let [a, b] = out;
            println!(
                "| {r} | {s}-{} | {:.4} %, {:.4}° ({} not ok) | {:.4} %, {:.4}° ({} not ok) |",
                s + length - 1,
                a.drift,
                a.rotation,
                a.not_ok,
                b.drift,
                b.rotation,
                b.not_ok
            );
        }
        results.push(out);
    }
    let n = results.len();
    let col =
        |k: usize, f: fn(&Outcome) -> f64| results.iter().map(|o| f(&o[k])).collect::<Vec<_>>();
    let drift = |o: &Outcome| o.drift;
    let rot = |o: &Outcome| o.rotation;
    let wins = |f: fn(&Outcome) -> f64| results.iter().filter(|o| f(&o[0]) < f(&o[1])).count();
    let not_ok: [usize; 2] = [0, 1].map(|k| results.iter().map(|o| o[k].not_ok).sum());
    println!(
        "\n| {which}, {n} runs of {length} frames | drift: mean, median | final rotation: mean, median | frames not ok |\n| --- | --- | --- | --- |"
    );
    for (k, name) in [(0, "window (defaults)"), (1, "frame to frame")] {
        println!(
            "| {name} | {:.4} %, {:.4} % | {:.4}°, {:.4}° | {} |",
            mean(&col(k, drift)),
            median(col(k, drift)),
            mean(&col(k, rot)),
            median(col(k, rot)),
            not_ok[k]
        );
    }
    // The paired difference (window - frame to frame) over the runs, ± its standard error.
    let paired = |f: fn(&Outcome) -> f64| {
        let d: Vec<f64> = results.iter().map(|o| f(&o[0]) - f(&o[1])).collect();
        let m = mean(&d);
        let var = d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (d.len().max(2) - 1) as f64;
        (m, (var / d.len().max(1) as f64).sqrt())
    };
    let (dd, sd) = paired(drift);
    let (dr, sr) = paired(rot);
    println!(
        "\nthe window smaller in {}/{n} runs (drift), {}/{n} (final rotation); window - frame to frame: drift {dd:+.4} ± {sd:.4} points, final rotation {dr:+.4}° ± {sr:.4}° (mean ± standard error)",
        wins(drift),
        wins(rot)
    );
    Ok(())
}
