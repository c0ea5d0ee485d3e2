//! The calibration told wrong: each rendered rig is rendered with its true calibration and
//! estimated with the right camera told slightly off (turned about its x, y or z axis, or its
//! principal point moved), and once with the true rig. One table row per case: the final drift
//! (% of the path), the path length's error, the final rotation error, the per-frame rotation
//! error and the frames that were `ok`; what the first pair's calibration check measured (the
//! rows' median offset, its difference between image halves, the corners matched) and whether
//! it warned.
//!
//! `cargo run --release --example told_wrong [-- paper car handheld] [--frames N]`
//! (default: the three rigs, 60 frames each; the paper's rover at most 30, before it reaches
//! the near field, which issue "hard motion" measures on its own).

use nalgebra::{UnitQuaternion, Vector3};
use stereovo::synth::SyntheticSequence;
use stereovo::{Params, StereoOdometry, StereoRig, TrackingStatus};

mod common;

/// How the right camera is told wrong.
#[derive(Clone, Copy)]
enum Wrong {
    Truth,
    /// Turned by this many degrees about the right camera's x (pitch), y (yaw: the
    /// convergence, which sets the disparity offset) or z (roll) axis.
    Turned(usize, f64),
    /// The right principal point moved (px).
    Cx(f64),
    Cy(f64),
}

impl Wrong {
    fn label(self) -> String {
        match self {
            Wrong::Truth => "true rig".into(),
            Wrong::Turned(a, d) => format!("right turned {d:+}° about {}", ["x", "y", "z"][a]),
            Wrong::Cx(p) => format!("right cx {p:+} px"),
            Wrong::Cy(p) => format!("right cy {p:+} px"),
        }
    }

    fn apply(self, rig: &StereoRig) -> StereoRig {
        let mut r = *rig;
        match self {
            Wrong::Truth => {}
            Wrong::Turned(a, deg) => {
                let mut axis = Vector3::zeros();
                axis[a] = 1.0;
                // A turn of the right camera about its own axis: applied after T_right_left.
                let q = UnitQuaternion::from_scaled_axis(axis * deg.to_radians());
                r.t_right_left = nalgebra::Isometry3::from_parts(
                    (q * r.t_right_left.translation.vector).into(),
                    q * r.t_right_left.rotation,
                );
            }
            Wrong::Cx(p) => r.right.cx += p,
            Wrong::Cy(p) => r.right.cy += p,
        }
        r
    }
}

fn row(name: &str, seq: &SyntheticSequence, wrong: Wrong, params: &Params) {
    let told = wrong.apply(&seq.rig);
    let mut vo = match StereoOdometry::new(&told, params) {
        Ok(vo) => vo,
        Err(e) => return println!("| {name} | {} | error: {e} |", wrong.label()),
    };
    for (l, r) in seq.left.iter().zip(&seq.right) {
        if let (Ok(lv), Ok(rv)) = (l.view(), r.view()) {
            if let Err(e) = vo.process(&lv, &rv) {
                return println!("| {name} | {} | error: {e} |", wrong.label());
            }
        }
    }
    // What the first pair's calibration check measured, and whether it warned.
    let warning = vo.calibration_health().map_or_else(
        || "-".to_string(),
        |h| {
            format!(
                "rows {:+.2} px, halves differ {:.2} px, {}/{} matched{}",
                h.row_offset_px,
                h.row_spread_px,
                h.matches,
                h.sampled,
                if h.warning.is_some() { "; warned" } else { "" }
            )
        },
    );
    let ok = vo
        .statuses()
        .iter()
        .filter(|&&s| s == TrackingStatus::Ok)
        .count();
    match stereovo::io::eval::evaluate(&seq.poses, vo.trajectory()) {
        Ok(ev) => {
            let est_len: f64 = vo
                .trajectory()
                .windows(2)
                .map(|w| (w[1].0.translation.vector - w[0].0.translation.vector).norm())
                .sum();
            println!(
                "| {name} | {} | {:.3} % | {:+.2} % | {:.4}° | {:.5}° | {ok}/{} | {warning} |",
                wrong.label(),
                ev.final_drift_percent,
                100.0 * (est_len / ev.path_length - 1.0),
                ev.final_rotation_error_deg,
                ev.mean_rpe_rotation_deg,
                vo.statuses().len()
            );
        }
        Err(e) => println!("| {name} | {} | error: {e} |", wrong.label()),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames = common::parsed(&args, "--frames").unwrap_or(60);
    let mut rigs: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| ["paper", "car", "handheld"].contains(a))
        .collect();
    if rigs.is_empty() {
        rigs = vec!["paper", "car", "handheld"];
    }
    let cases = [
        Wrong::Truth,
        Wrong::Turned(1, 0.05),
        Wrong::Turned(1, 0.1),
        Wrong::Turned(1, 0.3),
        Wrong::Turned(0, 0.1),
        Wrong::Turned(0, 0.3),
        Wrong::Turned(2, 0.3),
        Wrong::Cx(0.5),
        Wrong::Cx(1.0),
        Wrong::Cx(3.0),
        Wrong::Cy(1.0),
        Wrong::Cy(3.0),
    ];
    println!("| rig | told | final drift | path length | final rotation | rotation / frame | ok | first-pair check |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let params = Params::default();
    for name in rigs {
        let seq = match name {
            "paper" => stereovo::synth::scenarios::paper_rover(frames.min(30)),
            "car" => stereovo::synth::scenarios::car(frames),
            _ => stereovo::synth::scenarios::handheld(frames),
        };
        for w in cases {
            row(name, &seq, w, &params);
        }
    }
}
