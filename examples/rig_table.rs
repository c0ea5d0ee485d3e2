//! Runs the rendered rigs of `stereovo::scenarios` with the defaults (ranges derived from the
//! rig, self-check on) and with the old KITTI pixel defaults (256 px of disparity, 220 / 40 px
//! temporal windows, 50 px buckets, no self-check), and prints one table row per run: drift,
//! per-frame rotation error, the worst step of an `ok` frame, how often each check fired, and
//! the time per frame.
//! `cargo run --release --example rig_table [-- paper car handheld wide] [--threads N]`

use std::time::Instant;

use stereovo::eval::evaluate;
use stereovo::scenarios::{self, step_error};
use stereovo::synth::SyntheticSequence;
use stereovo::{Params, Pose, StereoOdometry};

fn old_defaults() -> Params {
    let mut p = Params::default();
    p.stereo.max_disparity = Some(
        std::env::var("OLD_MAX_DISPARITY")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(256),
    );
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    p.temporal.search_radius = Some(env("OLD_SEARCH_RADIUS", 220));
    p.temporal.search_radius_predicted = Some(env("OLD_SEARCH_RADIUS_PREDICTED", 40));
    p.harris.bucket_size = Some(env("OLD_BUCKET", 50));
    p.check.enabled = std::env::var("OLD_CHECK").is_ok();
    p
}

fn run(name: &str, label: &str, seq: &SyntheticSequence, params: &Params) {
    let mut vo = match StereoOdometry::new(&seq.rig, params) {
        Ok(v) => v,
        Err(e) => return println!("| {name} | {label} | error: {e} |"),
    };
    let (mut fired, mut weak_i, mut weak_r, mut pred, mut first, mut rejected) = (0, 0, 0, 0, 0, 0);
    let (mut worst_t, mut worst_r, mut bad_ok) = (0.0f64, 0.0f64, 0);
    let mut ms = Vec::new();
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        let t0 = Instant::now();
        let est = vo.process(&l.view().unwrap(), &r.view().unwrap());
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        let est = match est {
            Ok(e) => e,
            Err(e) => return println!("| {name} | {label} | frame {i}: error: {e} |"),
        };
        let Some(e) = est else { continue };
        let c = e.check;
        fired += c.fired() as usize;
        weak_i += c.weak_inliers as usize;
        weak_r += c.weak_ratio as usize;
        pred += c.prediction as usize;
        first += c.first_failed as usize;
        rejected += (!e.ok()) as usize;
        if e.ok() {
            let g = Pose(seq.poses[i - 1].0.inverse() * seq.poses[i].0).to_motion();
            let (dt, dr) = step_error(&g, &e.motion);
            worst_t = worst_t.max(dt);
            worst_r = worst_r.max(dr);
            bad_ok += (dt > 0.1 || dr > 0.2) as usize;
        }
    }
    let ev = evaluate(&seq.poses, vo.trajectory()).unwrap();
    ms.sort_by(f64::total_cmp);
    let p = vo.params();
    println!(
        "| {name} | {label} | {:.3} % | {:.4}° | {:.1} % / {:.3}° | {bad_ok} | {fired} ({weak_i}/{weak_r}/{pred}/{first}) | {rejected} | {:.1} | d ≤ {}, r {} / {}, bucket {} |",
        ev.final_drift_percent,
        ev.mean_rpe_rotation_deg,
        100.0 * worst_t,
        worst_r,
        ms[ms.len() / 2],
        p.stereo.max_disparity.unwrap_or(0),
        p.temporal.search_radius.unwrap_or(0),
        p.temporal.search_radius_predicted.unwrap_or(0),
        p.harris.bucket_size.unwrap_or(0),
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let threads = args
        .iter()
        .position(|a| a == "--threads")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let wanted: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| ["paper", "car", "handheld", "wide", "demo"].contains(a))
        .collect();
    let all = ["paper", "car", "handheld", "wide"];
    let names = if wanted.is_empty() {
        &all[..]
    } else {
        &wanted[..]
    };
    println!("| rig | params | final drift | mean rot. err./frame | worst ok step (trans / rot) | ok steps > 10 % or > 0.2° | check fired (weak inliers / ratio / prediction / first failed) | not ok | median ms/frame | ranges (px) |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for &name in names {
        let seq = match name {
            "paper" => scenarios::paper_rover(37),
            "car" => scenarios::car(20),
            "handheld" => scenarios::handheld(25),
            "demo" => stereovo::synth::demo_sequence(16),
            _ => scenarios::wide_baseline(12),
        };
        if let Some(dir) = args
            .iter()
            .position(|a| a == "--save")
            .and_then(|i| args.get(i + 1))
        {
            for (k, img) in [(0, &seq.left[0]), (1, &seq.left[seq.left.len() - 1])] {
                let path = std::path::Path::new(dir).join(format!("{name}_{k}.png"));
                stereovo::image::save_gray(img, &path).unwrap();
            }
        }
        let mut new = Params::default();
        new.threads = threads;
        let mut old = old_defaults();
        old.threads = threads;
        run(name, "defaults", &seq, &new);
        run(name, "old defaults", &seq, &old);
        // The self-check alone, on the old ranges that are too narrow for the near rigs.
        let mut old_checked = old;
        old_checked.check.enabled = true;
        run(name, "old defaults + check", &seq, &old_checked);
    }
}
