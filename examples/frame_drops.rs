//! A stretch of a rendered drive (by default the car's, `stereovo::synth::drives::car_drive`,
//! the 240 frames from 180 on, through its first 90° turn; `--drive rover` for the paper's
//! rig on `rover_drive`) fed as a user's recording may arrive:
//! with a pair repeated every `K` frames (`repeat K`: the same images twice; the truth does
//! not move), with only every `K`-th frame (`every K`), or with `N` frames missing from the
//! middle (`gap N`). Prints the frames `ok`, the `ok` frames whose step is more than 10 % (and
//! 2 cm) off the true step ("wrong"), the other statuses, and the final drift; with
//! `--verbose`, each frame that is not `ok` and each `ok` one the self-check looked at twice.
//! `--told-cx PX` tells the estimator the right camera's principal point `PX` pixels off (the
//! images are rendered with the true rig).
//!
//! `cargo run --release --example frame_drops -- [none|repeat K|every K|gap N] [--start S]
//! [--frames N] [--drive car|rover] [--told-cx PX] [--window N] [--threads N] [--no-check]
//! [--no-scale-space] [--cache DIR] [--out FILE] [--verbose]`
//! (`--out`: the trajectory, KITTI format)

use stereovo::io::eval::evaluate;
use stereovo::synth::drives::{car_drive, rover_drive};
use stereovo::{Params, Pose, StereoOdometry};

mod common;

fn main() -> stereovo::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |name: &str| common::flag(&args, name);
    let mode = args.first().cloned().unwrap_or("none".into());
    let k: usize = args
        .get(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(20)
        .max(1);
    let start: usize = value("--start").and_then(|v| v.parse().ok()).unwrap_or(180);
    let frames: usize = value("--frames")
        .and_then(|v| v.parse().ok())
        .unwrap_or(240);
    let verbose = args.iter().any(|a| a == "--verbose");
    let which = value("--drive").unwrap_or("car".into());
    let drive = match which.as_str() {
        "car" => car_drive(start + frames),
        "rover" => rover_drive(start + frames),
        other => {
            return Err(stereovo::Error::InvalidInput(format!(
                "--drive {other}: car or rover"
            )))
        }
    };
    // Indices of the drive's frames in the order they are fed.
    let idx: Vec<usize> = match mode.as_str() {
        "repeat" => (start..start + frames)
            .flat_map(|i| {
                let twice = (i - start) % k == k - 1;
                std::iter::repeat_n(i, if twice { 2 } else { 1 })
            })
            .collect(),
        "every" => (start..start + frames).step_by(k).collect(),
        "gap" => {
            let mid = start + frames / 2;
            (start..start + frames)
                .filter(|&i| i < mid || i >= mid + k)
                .collect()
        }
        _ => (start..start + frames).collect(),
    };
    let mut p = Params::default();
    p.threads = value("--threads").and_then(|v| v.parse().ok()).unwrap_or(1);
    if let Some(w) = value("--window").and_then(|v| v.parse().ok()) {
        p.window.size = w;
    }
    if let Some(r) = value("--search").and_then(|v| v.parse().ok()) {
        p.temporal.search_radius = Some(r);
    }
    if args.iter().any(|a| a == "--no-check") {
        p.check.enabled = false;
    }
    if args.iter().any(|a| a == "--no-scale-space") {
        p.scale_space.enabled = false;
    }
    let mut rig = drive.rig;
    if let Some(px) = value("--told-cx").and_then(|v| v.parse::<f64>().ok()) {
        rig.right.cx += px;
    }
    let mut vo = StereoOdometry::new(&rig, &p)?;
    let cache = value("--cache");
    let load = |i: usize| common::drive_frame(&drive, &which, cache.as_deref(), i);
    let (mut gt, mut steps) = (Vec::new(), Vec::new());
    let mut statuses = std::collections::BTreeMap::<String, usize>::new();
    let (mut ok, mut wrong) = (0usize, 0usize);
    for (n, &i) in idx.iter().enumerate() {
        let Some((l, r)) = load(i)? else { break };
        gt.push(Pose(drive.poses[idx[0]].0.inverse() * drive.poses[i].0));
        let est = vo.process(&l.view()?, &r.view()?)?;
        let Some(est) = est else { continue };
        *statuses.entry(est.status.to_string()).or_default() += 1;
        if est.ok() {
            ok += 1;
            let truth = Pose(drive.poses[idx[n - 1]].0.inverse() * drive.poses[i].0);
            let e = est.motion.to_pose().0.inverse() * truth.0;
            let (err, len) = (
                e.translation.vector.norm(),
                truth.0.translation.vector.norm(),
            );
            steps.push((n, err, len));
            if err > (0.1 * len).max(0.02) {
                wrong += 1;
                eprintln!(
                    "frame {n} (drive {i}): ok but {err:.3} off a {len:.3} step ({} inliers of {} \
                     matches, {:?})",
                    est.num_inliers, est.num_matches, est.check
                );
            } else if verbose && est.check.fired() {
                eprintln!(
                    "frame {n} (drive {i}): ok, {} inliers, {:.3} off a {len:.3} step, {:?}",
                    est.num_inliers, err, est.check
                );
            }
        } else if verbose {
            eprintln!("frame {n} (drive {i}): {} ({})", est.status, est.reason);
        }
    }
    if let Some(path) = value("--out") {
        stereovo::io::trajectory::save_trajectory(
            std::path::Path::new(&path),
            vo.trajectory(),
            stereovo::io::trajectory::TrajectoryFormat::Kitti,
            None,
        )?;
    }
    let ev = evaluate(&gt, vo.trajectory())?;
    let worst = steps
        .iter()
        .filter(|s| s.2 > 0.02)
        .map(|s| s.1 / s.2)
        .fold(0.0, f64::max);
    println!(
        "{mode} {k}: {} frames fed, {ok} ok, {wrong} wrong, {statuses:?}, worst ok step error {:.1} %, final drift {:.3} %",
        idx.len(),
        100.0 * worst,
        ev.final_drift_percent
    );
    Ok(())
}
