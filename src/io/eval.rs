//! Trajectory evaluation: the KITTI odometry devkit metrics (translational error in % and
//! rotational error in deg/m, averaged over all sub-sequences of 100, 200, ..., 800 m starting
//! every 10 frames), per-frame relative pose error, final drift as a percentage of path length,
//! final rotation error and ATE RMSE (no alignment: both trajectories start at the identity,
//! as `evo_ape` computes it without `--align`).

use crate::base::error::{Error, Result};
use crate::geometry::pose::{rotation_angle_deg, Pose};

/// Evaluation summary.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Frames compared.
    pub frames: usize,
    /// Length of the ground-truth path (trajectory units).
    pub path_length: f64,
    /// |t_est(N) - t_gt(N)| / path length · 100.
    pub final_drift_percent: f64,
    /// Geodesic angle between the final estimated and true orientations (deg).
    pub final_rotation_error_deg: f64,
    /// Mean per-frame relative rotation / translation error.
    pub mean_rpe_rotation_deg: f64,
    /// Mean per-frame relative translation error (trajectory units).
    pub mean_rpe_translation: f64,
    /// Largest per-frame relative rotation error (deg).
    pub max_rpe_rotation_deg: f64,
    /// Absolute trajectory error: RMS of the position errors (trajectory units), without
    /// alignment (both start at the same pose).
    pub ate_rmse: f64,
    /// KITTI devkit averages, when the path is at least 100 units long.
    pub kitti_translation_percent: Option<f64>,
    /// KITTI devkit rotation error (deg/m), when the path is long enough.
    pub kitti_rotation_deg_per_m: Option<f64>,
    /// Per-frame (i-1 → i) relative errors: (translation, rotation deg); entry 0 is for frame 1.
    pub rpe: Vec<(f64, f64)>,
}

fn relative(a: &Pose, b: &Pose) -> Pose {
    Pose(a.0.inverse() * b.0)
}

/// Evaluates frames `first..=last` of `est` against the same frames of `gt`, both re-based so
/// that frame `first` is the identity (a segment's own drift, as if the run had started there).
pub fn evaluate_range(gt: &[Pose], est: &[Pose], first: usize, last: usize) -> Result<Evaluation> {
    if gt.len() != est.len() {
        return Err(Error::InvalidInput(format!(
            "ground truth has {} poses, estimate {}",
            gt.len(),
            est.len()
        )));
    }
    if first >= last || last >= gt.len() {
        return Err(Error::InvalidInput(format!(
            "frame range {first}..={last} is not within 0..={} with at least two frames",
            gt.len().saturating_sub(1)
        )));
    }
    let rebase = |poses: &[Pose]| -> Vec<Pose> {
        let inv = poses[first].0.inverse();
        poses[first..=last]
            .iter()
            .map(|p| Pose(inv * p.0))
            .collect()
    };
    evaluate(&rebase(gt), &rebase(est))
}

/// The KITTI devkit's segment lengths (trajectory units).
const DEVKIT_LENGTHS: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];

/// The KITTI devkit's segment errors (evaluate_odometry.cpp) over segments of `lengths`
/// starting every 10th frame, `dist` the ground truth's path length at each frame: mean
/// translation error (% of the segment) and rotation error (deg per unit); `None` when the
/// path is shorter than every length.
fn segments(gt: &[Pose], est: &[Pose], dist: &[f64], lengths: &[f64]) -> Option<(f64, f64)> {
    let n = gt.len().min(est.len()).min(dist.len());
    let (mut ts, mut rs, mut cnt) = (0.0, 0.0, 0usize);
    for &len in lengths {
        for first in (0..n).step_by(10) {
            let Some(last_i) = (first..n).find(|&j| dist[j] > dist[first] + len) else {
                continue;
            };
            let e = relative(
                &relative(&gt[first], &gt[last_i]),
                &relative(&est[first], &est[last_i]),
            );
            ts += e.0.translation.vector.norm() / len;
            rs += rotation_angle_deg(&e.0.rotation.to_rotation_matrix().into_inner()) / len;
            cnt += 1;
        }
    }
    (cnt > 0).then(|| (100.0 * ts / cnt as f64, rs / cnt as f64))
}

/// The KITTI devkit's segment errors of `est` against `gt` (same length) over segments of
/// `lengths` instead of its 100..800: for a path of another scale (a rover's: fractions of its
/// length). Mean translation error in % and rotation error in deg per unit; `None` when the
/// path is shorter than every length.
pub fn segment_errors(gt: &[Pose], est: &[Pose], lengths: &[f64]) -> Result<Option<(f64, f64)>> {
    if gt.len() != est.len() {
        return Err(Error::InvalidInput(format!(
            "ground truth has {} poses, estimate {}",
            gt.len(),
            est.len()
        )));
    }
    if lengths.iter().any(|l| !(*l > 0.0 && l.is_finite())) {
        return Err(Error::InvalidInput(
            "segment lengths must be finite and > 0".into(),
        ));
    }
    let mut dist = vec![0.0; gt.len()];
    for i in 1..gt.len() {
        dist[i] =
            dist[i - 1] + (gt[i].0.translation.vector - gt[i - 1].0.translation.vector).norm();
    }
    Ok(segments(gt, est, &dist, lengths))
}

/// Evaluates `est` against `gt` (same length, `T_0_i` poses).
pub fn evaluate(gt: &[Pose], est: &[Pose]) -> Result<Evaluation> {
    if gt.len() != est.len() {
        return Err(Error::InvalidInput(format!(
            "ground truth has {} poses, estimate {}",
            gt.len(),
            est.len()
        )));
    }
    if gt.len() < 2 {
        return Err(Error::InvalidInput(
            "need at least two poses to evaluate".into(),
        ));
    }
    let n = gt.len();
    let mut dist = vec![0.0; n];
    for i in 1..n {
        dist[i] =
            dist[i - 1] + (gt[i].0.translation.vector - gt[i - 1].0.translation.vector).norm();
    }
    let path_length = dist[n - 1];
    let mut rpe = Vec::with_capacity(n - 1);
    for i in 1..n {
        let e = relative(
            &relative(&gt[i - 1], &gt[i]),
            &relative(&est[i - 1], &est[i]),
        );
        rpe.push((
            e.0.translation.vector.norm(),
            rotation_angle_deg(&e.0.rotation.to_rotation_matrix().into_inner()),
        ));
    }
    let ate = (gt
        .iter()
        .zip(est)
        .map(|(g, e)| (g.0.translation.vector - e.0.translation.vector).norm_squared())
        .sum::<f64>()
        / n as f64)
        .sqrt();
    let last = relative(&gt[n - 1], &est[n - 1]);
    let final_drift = (gt[n - 1].0.translation.vector - est[n - 1].0.translation.vector).norm();
    let kitti = segments(gt, est, &dist, &DEVKIT_LENGTHS);
    let m = (n - 1) as f64;
    Ok(Evaluation {
        frames: n,
        path_length,
        final_drift_percent: if path_length > 0.0 {
            100.0 * final_drift / path_length
        } else {
            f64::NAN
        },
        final_rotation_error_deg: rotation_angle_deg(
            &last.0.rotation.to_rotation_matrix().into_inner(),
        ),
        mean_rpe_rotation_deg: rpe.iter().map(|r| r.1).sum::<f64>() / m,
        mean_rpe_translation: rpe.iter().map(|r| r.0).sum::<f64>() / m,
        max_rpe_rotation_deg: rpe.iter().map(|r| r.1).fold(0.0, f64::max),
        ate_rmse: ate,
        kitti_translation_percent: kitti.map(|k| k.0),
        kitti_rotation_deg_per_m: kitti.map(|k| k.1),
        rpe,
    })
}

impl std::fmt::Display for Evaluation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "frames                      {}", self.frames)?;
        // Trajectory files carry no units: translations are in the calibration's (m for
        // KITTI, cm for the paper's rig).
        writeln!(
            f,
            "path length                 {:.4} (trajectory units)",
            self.path_length
        )?;
        writeln!(
            f,
            "final drift                 {:.4} % of path length",
            self.final_drift_percent
        )?;
        writeln!(
            f,
            "final rotation error        {:.4} deg",
            self.final_rotation_error_deg
        )?;
        writeln!(
            f,
            "mean per-frame rot. error   {:.5} deg (max {:.5})",
            self.mean_rpe_rotation_deg, self.max_rpe_rotation_deg
        )?;
        writeln!(
            f,
            "mean per-frame trans. error {:.5} (trajectory units)",
            self.mean_rpe_translation
        )?;
        writeln!(
            f,
            "ATE RMSE                    {:.5} (trajectory units)",
            self.ate_rmse
        )?;
        match (
            self.kitti_translation_percent,
            self.kitti_rotation_deg_per_m,
        ) {
            (Some(t), Some(r)) => write!(f, "KITTI segments 100..800     {t:.4} %  {r:.6} deg/m"),
            _ => write!(f, "KITTI segments 100..800     n/a (path shorter than 100)"),
        }
    }
}

/// Pairs two timestamped trajectories as TUM's `associate.py` and evo do: each estimate with
/// the nearest ground-truth stamp within `max_diff` (s), one to one, the closest pairs first.
/// Returns `(gt index, est index)` in estimate order.
pub fn associate(gt_times: &[f64], est_times: &[f64], max_diff: f64) -> Vec<(usize, usize)> {
    let mut order: Vec<usize> = (0..gt_times.len()).collect();
    order.sort_by(|&a, &b| gt_times[a].total_cmp(&gt_times[b]));
    let sorted: Vec<f64> = order.iter().map(|&k| gt_times[k]).collect();
    let mut cand: Vec<(f64, usize, usize)> = Vec::new();
    for (i, &t) in est_times.iter().enumerate() {
        let k = sorted.partition_point(|&g| g < t);
        let best = [k.wrapping_sub(1), k]
            .into_iter()
            .filter(|&k| k < sorted.len())
            .min_by(|&a, &b| (sorted[a] - t).abs().total_cmp(&(sorted[b] - t).abs()));
        if let Some(k) = best {
            let d = (sorted[k] - t).abs();
            if d <= max_diff {
                cand.push((d, order[k], i));
            }
        }
    }
    cand.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut used_g, mut used_e) = (vec![false; gt_times.len()], vec![false; est_times.len()]);
    let mut out = Vec::new();
    for (_, g, e) in cand {
        if !used_g[g] && !used_e[e] {
            used_g[g] = true;
            used_e[e] = true;
            out.push((g, e));
        }
    }
    out.sort_by_key(|p| p.1);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose::iso_from_rt;
    use nalgebra::{Matrix3, Vector3};

    /// `n` poses 1 unit apart straight ahead.
    fn straight(n: usize) -> Vec<Pose> {
        (0..n)
            .map(|i| {
                Pose(iso_from_rt(
                    &Matrix3::identity(),
                    &Vector3::new(0.0, 0.0, i as f64),
                ))
            })
            .collect()
    }

    #[test]
    fn perfect_and_scaled_trajectories() {
        let gt = straight(200);
        let e = evaluate(&gt, &gt).unwrap();
        assert_eq!(e.final_drift_percent, 0.0);
        assert_eq!(e.kitti_translation_percent, Some(0.0));
        // 1 % too long everywhere: 1 % drift, 1 % KITTI translational error.
        let est: Vec<Pose> = gt
            .iter()
            .map(|p| {
                Pose(iso_from_rt(
                    &Matrix3::identity(),
                    &(p.0.translation.vector * 1.01),
                ))
            })
            .collect();
        let e = evaluate(&gt, &est).unwrap();
        assert!((e.final_drift_percent - 1.0).abs() < 1e-9);
        // The devkit divides by the nominal length while the segment runs one frame past it
        // (101 m for 100 m here), so the figure is slightly above 1 %.
        let k = e.kitti_translation_percent.unwrap();
        assert!(k > 1.0 && k < 1.011, "{k}");
        assert!(evaluate(&gt[..3], &gt[..2]).is_err());
    }

    #[test]
    fn range_is_rebased_on_its_first_frame() {
        // Truth: straight 1 m steps. Estimate: a 0.1 rad yaw error on the first step only, so
        // the full run drifts sideways while frames 1.. are exact relative to frame 1.
        let gt = straight(20);
        let yaw = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 0.1).into_inner();
        let tilt = Pose(iso_from_rt(&yaw, &Vector3::new(0.0, 0.0, 1.0)));
        let est: Vec<Pose> = std::iter::once(gt[0])
            .chain(gt[..19].iter().map(|g| Pose(tilt.0 * g.0)))
            .collect();
        let full = evaluate(&gt, &est).unwrap();
        assert!(
            full.final_drift_percent > 5.0,
            "{}",
            full.final_drift_percent
        );
        let tail = evaluate_range(&gt, &est, 1, 19).unwrap();
        assert_eq!(tail.frames, 19);
        assert!(
            tail.final_drift_percent < 1e-9,
            "{}",
            tail.final_drift_percent
        );
        assert!(tail.final_rotation_error_deg < 1e-9);
        // The range's per-frame errors are the full run's, minus the frames outside it.
        assert_eq!(tail.rpe.len(), full.rpe.len() - 1);
        for (a, b) in tail.rpe.iter().zip(&full.rpe[1..]) {
            assert!(
                (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-9,
                "{a:?} {b:?}"
            );
        }
        assert!(evaluate_range(&gt, &est, 5, 5).is_err());
        assert!(evaluate_range(&gt, &est, 0, 20).is_err());
    }

    #[test]
    fn association_takes_the_nearest_stamp_once() {
        let gt = [0.0, 0.1, 0.2, 0.3, 0.4];
        // 3 ms late, one frame missing, one stamp far from any ground truth, one duplicate.
        let est = [0.003, 0.203, 0.204, 0.303, 0.9];
        assert_eq!(associate(&gt, &est, 0.01), vec![(0, 0), (2, 1), (3, 3)]);
        assert!(associate(&gt, &est, 0.001).is_empty());
    }
}
