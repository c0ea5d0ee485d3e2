//! The long rendered drives (`stereovo::synth::drives`) through the odometry, frame-to-frame
//! and with the sliding window, fed in turn frame by frame so that both see the same host:
//! KITTI devkit segment errors (the car: 100..800 m; the rover: the same eight fractions of
//! its path, 1/10 to 8/10), final drift, the worst `ok` step (its translation error over the
//! true step), ms/frame (median and 95th percentile) and the process's peak resident memory.
//!
//! `cargo run --release --example long_drive -- [car|rover] [--frames N] [--threads N]
//! [--only off|on] [--save-png DIR] [--every K] [--cache DIR]`, and the window's settings
//! `--window N --parallax F --max-frames N --tracked F --landmarks N --gate PX --huber PX
//! --no-edges --edge-weight W`, `--no-affine`, and `--lengths L1,L2,..` for the segment lengths. With
//! `--only` one estimator runs, so that the peak memory is its own. `--parallel` turns the
//! right camera parallel to the left (the rover's rig is toed in; give another `--cache`).

use std::time::Instant;

mod common;

use stereovo::io::eval::{evaluate, segment_errors, Evaluation};
use stereovo::synth::drives::{car_drive, rover_drive, Drive};
use stereovo::{Params, Pose, StereoOdometry};

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

struct Run {
    name: &'static str,
    vo: StereoOdometry,
    ms: Vec<f64>,
    not_ok: usize,
    /// Largest translation error of an `ok` frame's step, as a fraction of the true step.
    worst_step: f64,
}

fn main() -> stereovo::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |name: &str| common::flag(&args, name);
    let which = args
        .first()
        .filter(|a| !a.starts_with("--"))
        .cloned()
        .unwrap_or("car".into());
    let default_frames = if which == "rover" { 300 } else { 1000 };
    let frames: usize = value("--frames")
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_frames);
    let threads: usize = value("--threads").and_then(|v| v.parse().ok()).unwrap_or(1);
    let every: usize = value("--every")
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
        .max(1);
    let mut drive: Drive = if which == "rover" {
        rover_drive(frames)
    } else {
        car_drive(frames)
    };
    if args.iter().any(|a| a == "--parallel") {
        // The right camera beside the left, parallel to it: rectified as rendered.
        let t = drive.rig.t_right_left.translation.vector.norm();
        drive.rig.t_right_left = nalgebra::Isometry3::translation(-t, 0.0, 0.0);
    }
    if let Some(dir) = value("--save-png") {
        std::fs::create_dir_all(&dir).map_err(|e| stereovo::Error::InvalidInput(e.to_string()))?;
        for i in (0..drive.len()).step_by(every) {
            if let Some((l, _)) = drive.frame(i) {
                stereovo::base::image::save_gray(
                    &l,
                    &std::path::Path::new(&dir).join(format!("{i:06}.png")),
                )?;
            }
        }
        return Ok(());
    }
    let only = value("--only");
    let mut runs = Vec::new();
    let window: usize = value("--window")
        .and_then(|v| v.parse().ok())
        .unwrap_or(Params::default().window.size);
    let parallax: Option<f64> = value("--parallax").and_then(|v| v.parse().ok());
    let max_frames: Option<usize> = value("--max-frames").and_then(|v| v.parse().ok());
    let landmarks: Option<usize> = value("--landmarks").and_then(|v| v.parse().ok());
    let tracked: Option<f64> = value("--tracked").and_then(|v| v.parse().ok());
    for (name, size) in [("frame-to-frame", 0usize), ("window", window)] {
        let key = if size == 0 { "off" } else { "on" };
        if only.as_deref().is_some_and(|o| o != key) {
            continue;
        }
        let mut p = Params::default();
        p.threads = threads;
        p.window.size = size;
        if let Some(v) = parallax {
            p.window.parallax = v;
        }
        if let Some(v) = max_frames {
            p.window.max_frames = v;
        }
        if args.iter().any(|a| a == "--no-edges") {
            p.window.odometry_edges = false;
        }
        if args.iter().any(|a| a == "--no-affine") {
            p.window.affine = false;
        }
        if let Some(v) = value("--edge-weight").and_then(|v| v.parse().ok()) {
            p.window.edge_weight = v;
        }
        if let Some(v) = value("--gate").and_then(|v| v.parse().ok()) {
            p.window.gate_px = v;
        }
        if let Some(v) = value("--gate-spread").and_then(|v| v.parse().ok()) {
            p.window.gate_spread = v;
        }
        if let Some(v) = value("--huber").and_then(|v| v.parse().ok()) {
            p.window.huber = v;
        }
        if let Some(v) = tracked {
            p.window.min_tracked_fraction = v;
        }
        if let Some(v) = landmarks {
            p.window.landmarks = v;
        }
        runs.push(Run {
            name,
            vo: StereoOdometry::new(&drive.rig, &p)?,
            ms: vec![],
            not_ok: 0,
            worst_step: 0.0,
        });
    }
    let cache = value("--cache");
    let load = |i: usize| common::drive_frame(&drive, &which, cache.as_deref(), i);
    let mut gt = Vec::new();
    for i in (0..drive.len()).step_by(every) {
        let Some((l, r)) = load(i)? else { break };
        gt.push(drive.poses[i]);
        let truth = (gt.len() > 1).then(|| gt[gt.len() - 2].0.inverse() * gt[gt.len() - 1].0);
        for run in &mut runs {
            let t = Instant::now();
            let est = run.vo.process(&l.view()?, &r.view()?)?;
            run.ms.push(t.elapsed().as_secs_f64() * 1e3);
            if let (Some(e), Some(t)) = (est.as_ref().filter(|e| e.ok()), truth) {
                let err = (e.motion.to_pose().0.inverse() * t)
                    .translation
                    .vector
                    .norm();
                let len = t.translation.vector.norm();
                if len > 0.0 {
                    run.worst_step = run.worst_step.max(err / len);
                }
            }
            if let Some(e) = est.filter(|e| !e.ok()) {
                run.not_ok += 1;
                if std::env::var("LD_VERBOSE").is_ok() {
                    eprintln!("{} frame {i}: {} ({})", run.name, e.status, e.reason);
                }
            }
        }
    }
    let path = drive.path_length();
    let lengths: Vec<f64> = if let Some(l) = value("--lengths") {
        l.split(',').filter_map(|x| x.parse().ok()).collect()
    } else if which == "rover" {
        (1..=8).map(|k| path * k as f64 / 10.0).collect()
    } else {
        (1..=8).map(|k| 100.0 * k as f64).collect()
    };
    println!(
        "{which}: {} frames, path {path:.1}, {threads} thread(s)",
        gt.len()
    );
    for run in &mut runs {
        let traj = run.vo.trajectory().to_vec();
        let ev: Evaluation = evaluate(&gt, &traj)?;
        let (t, r) = segment_errors(&gt, &traj, &lengths)?.unwrap_or((f64::NAN, f64::NAN));
        let len = |p: &[Pose]| -> f64 {
            p.windows(2)
                .map(|w| (w[1].0.translation.vector - w[0].0.translation.vector).norm())
                .sum()
        };
        let scale = len(&traj) / len(&gt) - 1.0;
        run.ms.sort_by(f64::total_cmp);
        let q = |f: f64| run.ms[((run.ms.len() - 1) as f64 * f).round() as usize];
        println!(
            "{:15} segments {t:.3} % {r:.5} deg/unit | length {:+.3} % | final drift {:.3} % rot {:.3} deg | not ok {} | worst ok step {:.1} % | ms/frame median {:.2} p95 {:.2}",
            run.name, 100.0 * scale, ev.final_drift_percent, ev.final_rotation_error_deg, run.not_ok, 100.0 * run.worst_step, q(0.5), q(0.95)
        );
    }
    println!("peak RSS {:.1} MB", peak_rss_mb());
    Ok(())
}
