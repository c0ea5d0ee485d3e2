//! The calibration told wrong: each rendered rig is rendered with its true calibration and
//! estimated with the right camera told slightly off (turned about its x, y or z axis, or its
//! principal point moved), without the self-calibration and with it (the defaults), and once
//! with the true rig. One table row per case: the final drift (% of the path) and the path
//! length's error without and with the correction, the true rig's drift and the ratio, the
//! final rotation error, the rows' correction made on the first pair (the parts applied, ±
//! their sigmas, the rows' offset before and after, and whether the corrected rig was taken
//! as rectified), the disparity offset the self-calibration estimated (± its sigma, as an
//! angle too, and what it applied), the frame it converged at, the frames that were `ok`, and
//! what the first pair's calibration check measured (the rows' median offset, the corners
//! matched, the rows' xy term read as a turn about the vertical axis, the fit's residual) and
//! whether it warned.
//!
//! `cargo run --release --example told_wrong [-- paper car handheld] [--frames N] [--only TEXT]
//! [--steps]` (default: the three rigs, 60 frames each; the paper's rover at most 30, before it
//! reaches the near field, which issue "hard motion" measures on its own; the car at most 40,
//! before its turn takes it through the street's left wall). `--steps` prints each corrected
//! run's frames and step errors to stderr.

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

/// One run of `seq` with the rig told `wrong`: the evaluation, the frames `ok`, the first-pair
/// check, and the self-calibration's estimate with the frame it converged at.
struct Run {
    drift: f64,
    length_error: f64,
    rotation: f64,
    ok: usize,
    frames: usize,
    check: String,
    estimate: Option<stereovo::CalibrationEstimate>,
    converged_at: Option<usize>,
}

/// With `steps`, each frame's result and each step's error against the truth go to stderr.
fn run(
    seq: &SyntheticSequence,
    told: &StereoRig,
    params: &Params,
    steps: bool,
) -> Result<Run, String> {
    let mut vo = StereoOdometry::new(told, params).map_err(|e| e.to_string())?;
    let mut converged_at = None;
    for (i, (l, r)) in seq.left.iter().zip(&seq.right).enumerate() {
        if let (Ok(lv), Ok(rv)) = (l.view(), r.view()) {
            let est = vo.process(&lv, &rv).map_err(|e| e.to_string())?;
            if let (true, Some(e)) = (steps, est) {
                eprintln!(
                    "frame {i} {:?}: {} features, {} matches, {} inliers, reference {} {}",
                    e.status,
                    e.num_features,
                    e.num_matches,
                    e.num_inliers,
                    e.reference_frame,
                    e.reason
                );
            }
        }
        if converged_at.is_none() && vo.calibration_estimate().is_some_and(|e| e.converged) {
            converged_at = Some(i);
        }
    }
    // What the first pair's calibration check measured, and whether it warned.
    let check = vo.calibration_health().map_or_else(
        || "-".to_string(),
        |h| {
            format!(
                "rows {:+.2} px, {}/{} matched, yaw from rows {}{}",
                h.row_offset_px,
                h.matches,
                h.sampled,
                h.row_fit.map_or("-".into(), |f| format!(
                    "{:+.4}° ± {:.4}° (fit of {}, residual {:.2} px)",
                    f.rotation[1].to_degrees(),
                    f.sigma[1].to_degrees(),
                    f.used,
                    f.residual_px
                )),
                if h.warning.is_some() { "; warned" } else { "" }
            )
        },
    );
    let ok = vo
        .statuses()
        .iter()
        .filter(|&&s| s == TrackingStatus::Ok)
        .count();
    if steps {
        let t = vo.trajectory();
        for (i, w) in t.windows(2).enumerate() {
            let est = w[0].0.inverse() * w[1].0;
            let gt = seq.poses[i].0.inverse() * seq.poses[i + 1].0;
            let e = est.inverse() * gt;
            eprintln!(
                "step {i} {:?}: length {:.5} ({:+.2} % of the true), error {:.5}, rotation error {:.4}°",
                vo.statuses()[i + 1],
                est.translation.vector.norm(),
                100.0 * (est.translation.vector.norm() / gt.translation.vector.norm() - 1.0),
                e.translation.vector.norm(),
                e.rotation.angle().to_degrees()
            );
        }
    }
    let ev =
        stereovo::io::eval::evaluate(&seq.poses, vo.trajectory()).map_err(|e| e.to_string())?;
    let est_len: f64 = vo
        .trajectory()
        .windows(2)
        .map(|w| (w[1].0.translation.vector - w[0].0.translation.vector).norm())
        .sum();
    Ok(Run {
        drift: ev.final_drift_percent,
        length_error: 100.0 * (est_len / ev.path_length - 1.0),
        rotation: ev.final_rotation_error_deg,
        ok,
        frames: vo.statuses().len(),
        check,
        estimate: vo.calibration_estimate(),
        converged_at,
    })
}

/// The table row of `seq` told `wrong`: without the correction, with it, and the true rig's
/// drift `truth` beside them.
fn row(name: &str, seq: &SyntheticSequence, wrong: Wrong, truth: f64, steps: bool) {
    let told = wrong.apply(&seq.rig);
    let mut off = Params::default();
    off.selfcal.enabled = false;
    let (without, with) = match (
        run(seq, &told, &off, false),
        run(seq, &told, &Params::default(), steps),
    ) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => {
            return println!("| {name} | {} | error: {e} |", wrong.label())
        }
    };
    // The parts of the rows' correction that were applied, ± their sigmas.
    let rows = with
        .estimate
        .and_then(|e| e.rows)
        .map_or_else(|| "-".to_string(), |c| c.summary());
    let estimate = with.estimate.map_or_else(
        || "-".to_string(),
        |e| {
            format!(
                "{:+.3} ± {:.3} px + {:+.3} ± {:.3} px·x² (convergence {:+.4}° ± {:.4}°, cx \
                 {:+.3} ± {:.3} px){}",
                e.disparity_offset_px,
                e.disparity_offset_sigma_px,
                e.disparity_curvature_px,
                e.disparity_curvature_sigma_px,
                e.convergence_deg,
                e.convergence_sigma_deg,
                e.cx_error_px,
                e.cx_error_sigma_px,
                if e.blocked.is_some() {
                    ", not applied (rows off)".into()
                } else if e.corrections > 0 {
                    format!(
                        ", applied {:+.3} + {:+.3}·x²",
                        e.applied_px, e.applied_curvature_px
                    )
                } else {
                    ", kept".into()
                }
            )
        },
    );
    println!(
        "| {name} | {} | {:.3} % ({:+.2} %) | {:.3} % ({:+.2} %) | {:.3} % | {:.2}x | {:.4}° | {rows} | {estimate} | {} | {}/{} | {}/{} | {} |",
        wrong.label(),
        without.drift,
        without.length_error,
        with.drift,
        with.length_error,
        truth,
        with.drift / truth.max(1e-9),
        with.rotation,
        with.converged_at.map_or("-".into(), |f| f.to_string()),
        without.ok,
        without.frames,
        with.ok,
        with.frames,
        with.check
    );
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
    let steps = args.iter().any(|a| a == "--steps");
    // `--only TEXT`: the cases whose label holds TEXT (e.g. "about x", "cy").
    let only = args
        .iter()
        .position(|a| a == "--only")
        .and_then(|i| args.get(i + 1).cloned());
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
    println!("| rig | told | drift without correction (path length) | drift with it | true rig | with / true | final rotation, with | rows corrected | disparity offset estimated | converged at frame | ok without | ok with | first-pair check |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for name in rigs {
        let seq = match name {
            "paper" => stereovo::synth::scenarios::paper_rover(frames.min(30)),
            // The car's turn takes it through the street's left wall at frame 42 (three
            // frames lost whatever the calibration), so it is measured before it.
            "car" => stereovo::synth::scenarios::car(frames.min(40)),
            _ => stereovo::synth::scenarios::handheld(frames),
        };
        let truth = run(&seq, &seq.rig, &Params::default(), false).map_or(f64::NAN, |r| r.drift);
        for w in cases {
            if only
                .as_ref()
                .is_some_and(|o| !w.label().contains(o.as_str()))
            {
                continue;
            }
            row(name, &seq, w, truth, steps);
        }
    }
}
