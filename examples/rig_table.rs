//! Runs the rendered rigs of `stereovo::synth::scenarios` with the defaults (ranges derived from the
//! rig, self-check on, sliding window on), frame to frame (the window off), the defaults without the self-check, fixed KITTI pixel ranges (256 px of disparity, 220 / 40 px
//! temporal windows, 50 px buckets, no self-check) and with those plus the self-check, and
//! prints one table row per run: drift, per-frame rotation error, the worst step of an `ok`
//! frame, how often each check fired, and the median time per frame.
//!
//! `cargo run --release --example rig_table [-- paper car handheld wide demo] [--threads N]
//! [--save DIR] [--window N [--edge-weight W]]` (`--save` writes each rig's first and last left
//! image; `--window` adds a row of the defaults with that window size). The KITTI ranges'
//! values can be changed for experiments with `OLD_MAX_DISPARITY`, `OLD_SEARCH_RADIUS`,
//! `OLD_SEARCH_RADIUS_PREDICTED` and `OLD_BUCKET`.

use stereovo::synth::scenarios::{self, score};
use stereovo::synth::SyntheticSequence;
use stereovo::Params;

mod common;

fn kitti_ranges() -> Params {
    let env = |k: &str, d: usize| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let mut p = Params::default();
    p.stereo.max_disparity = Some(env("OLD_MAX_DISPARITY", 256));
    p.temporal.search_radius = Some(env("OLD_SEARCH_RADIUS", 220));
    p.temporal.search_radius_predicted = Some(env("OLD_SEARCH_RADIUS_PREDICTED", 40));
    p.harris.bucket_size = Some(env("OLD_BUCKET", 50));
    p.check.enabled = false;
    p
}

fn row(name: &str, label: &str, seq: &SyntheticSequence, params: &Params) {
    let r = match score(seq, params) {
        Ok(r) => r,
        Err(e) => return println!("| {name} | {label} | error: {e} |"),
    };
    let (ev, c, p) = (&r.evaluation, &r.checks, &r.params);
    println!(
        "| {name} | {label} | {:.3} % | {:.4}° | {:.1} % / {:.3}° | {} | {} ({}/{}/{}/{}) | {} | {:.1} | d ≤ {}, r {} / {}, bucket {} |",
        ev.final_drift_percent,
        ev.mean_rpe_rotation_deg,
        100.0 * r.worst_ok_step.0,
        r.worst_ok_step.1,
        r.wrong_ok_steps,
        c.fired,
        c.weak_inliers,
        c.weak_ratio,
        c.prediction,
        c.first_failed,
        r.not_ok,
        r.median_ms,
        p.stereo.max_disparity.unwrap_or(0),
        p.temporal.search_radius.unwrap_or(0),
        p.temporal.search_radius_predicted.unwrap_or(0),
        p.harris.bucket_size.unwrap_or(0),
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let value = |name: &str| common::flag(&args, name);
    let threads = value("--threads").and_then(|v| v.parse().ok()).unwrap_or(1);
    let all = ["paper", "car", "handheld", "wide", "demo"];
    let wanted: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| all.contains(a))
        .collect();
    let names = if wanted.is_empty() {
        &all[..4]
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
        if let Some(dir) = value("--save") {
            for (k, img) in [(0, &seq.left[0]), (1, &seq.left[seq.left.len() - 1])] {
                let path = std::path::Path::new(&dir).join(format!("{name}_{k}.png"));
                if let Err(e) = stereovo::base::image::save_gray(img, &path) {
                    eprintln!("{e}");
                }
            }
        }
        let mut new = Params::default();
        new.threads = threads;
        let mut kitti = kitti_ranges();
        kitti.threads = threads;
        row(name, "defaults", &seq, &new);
        let mut f2f = new;
        f2f.window.size = 0;
        row(name, "frame to frame (no window)", &seq, &f2f);
        if let Some(size) = common::parsed::<usize>(&args, "--window") {
            let mut w = new;
            w.window.size = size;
            if let Some(e) = common::parsed::<f64>(&args, "--edge-weight") {
                w.window.edge_weight = e;
            }
            let label = format!("window {size}, edges x{}", w.window.edge_weight);
            row(name, &label, &seq, &w);
        }
        // What the self-check costs (and changes) on the same rig.
        let mut unchecked = new;
        unchecked.check.enabled = false;
        row(name, "defaults, no check", &seq, &unchecked);
        row(name, "KITTI ranges", &seq, &kitti);
        // The self-check alone, on the KITTI ranges, too narrow for the near rigs.
        kitti.check.enabled = true;
        row(name, "KITTI ranges + check", &seq, &kitti);
    }
}
