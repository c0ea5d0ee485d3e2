//! How honest the covariance is: the normalised estimation error squared (NEES) of every `ok`
//! frame's `PoseEstimate::covariance` on rendered sequences with exact ground truth, and of
//! the covariance chained along the trajectory (as the ROS node publishes it: independent
//! per-frame covariances plus the summed systematic factors, `io::odom::ChainedCovariance`)
//! over windows of 10, 50 and 200 frames, each chained afresh from its first frame as an
//! `odom` started there would be. xi = log(pose⁻¹ T_true) (first order: translation, rotation vector),
//! NEES = xiᵀ C⁻¹ xi; a consistent 6-dof covariance gives a mean of 6 and a 95th percentile
//! of 12.6. Also the per-axis ratio mean(xi_k²) / mean(C_kk) (1 when consistent).
//!
//!     cargo run --release --example nees [-- --frames 60 --drive 200 --window]

use nalgebra::{Isometry3, Matrix6, Vector6};
use stereovo::geometry::camera::StereoRig;
use stereovo::io::odom::{chained_windows, ChainStep};
use stereovo::synth::drives::car_drive;
use stereovo::synth::scenarios;
use stereovo::{Params, Pose, StereoOdometry};

fn xi_of(e: &Isometry3<f64>) -> Vector6<f64> {
    let t = e.translation.vector;
    let w = e.rotation.scaled_axis();
    Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
}

#[derive(Default)]
struct Stats {
    nees: Vec<f64>,
    sq: Vector6<f64>,
    var: Vector6<f64>,
}

impl Stats {
    fn add(&mut self, xi: &Vector6<f64>, c: &Matrix6<f64>) {
        if let Some(ci) = c.try_inverse() {
            self.nees.push((xi.transpose() * ci * xi)[0]);
            for k in 0..6 {
                self.sq[k] += xi[k] * xi[k];
                self.var[k] += c[(k, k)];
            }
        }
    }
    fn line(&self) -> String {
        let mut v = self.nees.clone();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n == 0 {
            return "no frames".into();
        }
        let mean = v.iter().sum::<f64>() / n as f64;
        let p95 = v[((n as f64 * 0.95) as usize).min(n - 1)];
        let axes: Vec<String> = (0..6)
            .map(|k| format!("{:.2}", self.sq[k] / self.var[k]))
            .collect();
        format!(
            "n {n:4}  mean {mean:6.2}  p95 {p95:6.2}  axes (tx ty tz rx ry rz) {}",
            axes.join(" ")
        )
    }
}

/// Runs `frames` pairs (from `pair(i)`) and scores per-frame and chained covariances.
fn run(
    name: &str,
    rig: &StereoRig,
    truth: &[Pose],
    params: &Params,
    mut pair: impl FnMut(usize) -> Option<(stereovo::GrayImage, stereovo::GrayImage)>,
) -> stereovo::Result<()> {
    let verbose = std::env::var_os("NEES_VERBOSE").is_some();
    let mut vo = StereoOdometry::new(rig, params)?;
    let mut frame = Stats::default();
    let mut steps: Vec<ChainStep> = Vec::new();
    for i in 0..truth.len() {
        let Some((l, r)) = pair(i) else { break };
        let est = vo.process(&l.view()?, &r.view()?)?;
        let Some(e) = est else {
            steps.push((i, None));
            continue;
        };
        let rf = e.reference_frame;
        let measured = e.measured();
        steps.push((rf, measured));
        let Some((c, _)) = measured else { continue };
        let t_true = truth[rf].0.inverse() * truth[i].0;
        // Against the reference frame, as the covariance is (`pose` is the step from the
        // previous frame, which differs while a keyframe is kept).
        let traj = vo.trajectory();
        let rel = traj[rf].0.inverse() * traj[i].0;
        let xi = xi_of(&(rel.inverse() * t_true));
        frame.add(&xi, &c);
        if let (Some(&nees), true) = (frame.nees.last(), verbose) {
            if nees > 50.0 {
                println!(
                    "  frame {i} (ref {rf}): NEES {nees:.0}, error t {:.2e} r {:.2e} deg, sigma t {:.2e} r {:.2e} deg, step {:.3e}, inliers {}",
                    xi.fixed_rows::<3>(0).norm(),
                    xi.fixed_rows::<3>(3).norm().to_degrees(),
                    (c[(0, 0)] + c[(1, 1)] + c[(2, 2)]).sqrt(),
                    (c[(3, 3)] + c[(4, 4)] + c[(5, 5)]).sqrt().to_degrees(),
                    rel.translation.vector.norm(),
                    e.num_inliers
                );
            }
        }
    }
    println!("{name:10} per frame   {}", frame.line());
    let traj = vo.trajectory();
    for w in [10usize, 50, 200] {
        let mut s = Stats::default();
        for (start, end, c) in chained_windows(&steps, traj, w) {
            let rel = traj[start].0.inverse() * traj[end].0;
            let t_true = truth[start].0.inverse() * truth[end].0;
            s.add(&xi_of(&(rel.inverse() * t_true)), &c);
        }
        if !s.nees.is_empty() {
            println!("{name:10} chained {w:3} {}", s.line());
        }
    }
    Ok(())
}

fn main() -> stereovo::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str, d: usize| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (n, drive_n) = (value("--frames", 60), value("--drive", 200));
    // The front end's covariance, so by default the window (which refines the reference
    // frames' poses after their measurement) is off; `--window` scores the defaults, the
    // errors taken against the trajectory as the window leaves it.
    let mut p = Params::default();
    if !args.iter().any(|a| a == "--window") {
        p.window.size = 0;
    }
    for (name, seq) in [
        ("rover", scenarios::paper_rover(n)),
        ("car", scenarios::car(n)),
        ("handheld", scenarios::handheld(n)),
        ("wide", scenarios::wide_baseline(n)),
    ] {
        let (l, r) = (&seq.left, &seq.right);
        run(name, &seq.rig, &seq.poses, &p, |i| {
            Some((l.get(i)?.clone(), r.get(i)?.clone()))
        })?;
    }
    if drive_n > 0 {
        let d = car_drive(drive_n);
        run("car drive", &d.rig, &d.poses, &p, |i| d.frame(i))?;
    }
    Ok(())
}
