//! The sliding-window bundle adjustment: the poses of a few keyframes and the 3-D landmarks
//! they observe, refined together by Levenberg-Marquardt on the Huber-weighted stereo
//! reprojection error (u, v, u_r) of every observation (Triggs et al., "Bundle adjustment —
//! a modern synthesis", 2000). Each landmark's 3x3 block is eliminated by the Schur
//! complement, the reduced camera system (6 unknowns per free keyframe, dense: a window is
//! small) is solved by Cholesky, and the landmarks are back-substituted. The first `fixed`
//! poses are held where they are: they fix the gauge (a fixed-lag window).

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, Matrix3x6, Matrix6, Vector3};

use super::refine::{d_point_d_xi, huber_diagonal, residual, stereo_jacobian};
use crate::geometry::pose::{adjoint, left_perturbed};
use crate::geometry::{RectifiedStereo, StereoObs};

/// One observation: keyframe `frame` saw landmark `point` at `obs` (rectified pixels).
#[derive(Debug, Clone, Copy)]
pub struct WindowObs {
    /// Index into the poses.
    pub frame: usize,
    /// Index into the points.
    pub point: usize,
    /// Where it was seen.
    pub obs: StereoObs,
}

/// A measured relative motion between two keyframes, `z = T_b_a` (the front end's chain of
/// frame-to-frame motions), with its information (inverse covariance of the left
/// perturbation ξ = (v, ω)).
#[derive(Debug, Clone, Copy)]
pub struct PoseEdge {
    /// Index of the earlier pose.
    pub a: usize,
    /// Index of the later pose.
    pub b: usize,
    /// `T_b_a` as measured.
    pub z: Isometry3<f64>,
    /// Its information matrix.
    pub information: Matrix6<f64>,
}

/// The window's problem: observations, relative-motion edges, and how to solve it.
#[derive(Debug, Clone, Copy)]
pub struct WindowProblem<'a> {
    /// The rectified geometry the observations are in.
    pub g: &'a RectifiedStereo,
    /// Every observation of a landmark.
    pub obs: &'a [WindowObs],
    /// Relative motions measured between keyframes.
    pub edges: &'a [PoseEdge],
    /// Poses held where they are (the first ones; at least one).
    pub fixed: usize,
    /// Levenberg-Marquardt iterations at most.
    pub iterations: usize,
    /// Huber threshold of the reprojection cost (px).
    pub huber: f64,
}

/// The error of edge `e` under `poses`: log(T_b T_a⁻¹ z⁻¹) as (translation, rotation vector),
/// first order.
fn edge_residual(e: &PoseEdge, poses: &[Isometry3<f64>]) -> nalgebra::Vector6<f64> {
    let d = poses[e.b] * poses[e.a].inverse() * e.z.inverse();
    let w = d.rotation.scaled_axis();
    let t = d.translation.vector;
    nalgebra::Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
}

/// What [`window_ba`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WindowBaStats {
    /// Iterations run (accepted or not).
    pub iterations: usize,
    /// Robust cost before and after (half the sum of Huber losses, px²).
    pub initial_cost: f64,
    /// Robust cost after.
    pub final_cost: f64,
    /// Observations used (in front of their camera).
    pub observations: usize,
}

/// Huber loss of one residual vector (per component), halved as in least squares.
fn huber_cost(r: &Vector3<f64>, k: f64) -> f64 {
    r.iter()
        .map(|&e| {
            let a = e.abs();
            if a <= k {
                0.5 * e * e
            } else {
                k * (a - 0.5 * k)
            }
        })
        .sum()
}

fn cost(pb: &WindowProblem<'_>, poses: &[Isometry3<f64>], points: &[Vector3<f64>]) -> (f64, usize) {
    let (g, obs, huber) = (pb.g, pb.obs, pb.huber);
    let mut c: f64 = pb
        .edges
        .iter()
        .map(|e| {
            let r = edge_residual(e, poses);
            0.5 * (r.transpose() * e.information * r)[0]
        })
        .sum();
    let mut n = 0;
    for o in obs {
        let p = poses[o.frame]
            .transform_point(&points[o.point].into())
            .coords;
        if let Some(r) = residual(g, &p, &o.obs) {
            c += huber_cost(&r, huber);
            n += 1;
        }
    }
    (c, n)
}

/// The variance of one reprojection residual component (px²) under `poses` and `points`, from
/// the median of the squared components (÷ 0.455, the median of χ²₁), so that outliers do not
/// inflate it. `None` without observations in front of their camera.
pub fn residual_variance(
    g: &RectifiedStereo,
    obs: &[WindowObs],
    poses: &[Isometry3<f64>],
    points: &[Vector3<f64>],
) -> Option<f64> {
    let mut sq: Vec<f64> = obs
        .iter()
        .filter_map(|o| {
            let p = poses
                .get(o.frame)?
                .transform_point(&(*points.get(o.point)?).into());
            residual(g, &p.coords, &o.obs)
        })
        .flat_map(|r| [r.x * r.x, r.y * r.y, r.z * r.z])
        .collect();
    if sq.is_empty() {
        return None;
    }
    let mid = sq.len() / 2;
    let (_, m, _) = sq.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m / 0.455)
}

/// Refines `poses` (`T_k_w`, world into keyframe k's rectified left frame) and `points`
/// (world) in place over `obs`, holding the first `fixed` poses (at least one). Stops after
/// `iterations` or when the step is negligible. A point seen by fewer than two keyframes is
/// left where it is (it constrains nothing).
pub fn window_ba(
    pb: &WindowProblem<'_>,
    poses: &mut [Isometry3<f64>],
    points: &mut [Vector3<f64>],
) -> WindowBaStats {
    let (g, obs, iterations, huber) = (pb.g, pb.obs, pb.iterations, pb.huber);
    let fixed = pb.fixed.max(1).min(poses.len());
    let free = poses.len() - fixed;
    let (c0, n0) = cost(pb, poses, points);
    let mut stats = WindowBaStats {
        iterations: 0,
        initial_cost: c0,
        final_cost: c0,
        observations: n0,
    };
    if free == 0 || (obs.is_empty() && pb.edges.is_empty()) {
        return stats;
    }
    let dim = 6 * free;
    // Observations grouped by point (indices into obs).
    let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); points.len()];
    for (i, o) in obs.iter().enumerate() {
        by_point[o.point].push(i);
    }
    let mut lambda = 1e-4;
    let mut cur_cost = c0;
    // Per point: H_pp⁻¹, b_p and its couplings (free pose slot, H_kp) for the back-substitution.
    let mut couplings: Vec<(usize, nalgebra::Matrix6x3<f64>)> = Vec::new();
    // The reduced system by blocks (free x free, 6x6 each), assembled densely for the solve.
    let mut blocks = vec![Matrix6::<f64>::zeros(); free * free];
    let mut rhs_blocks = vec![nalgebra::Vector6::<f64>::zeros(); free];
    // Per point: H_pp⁻¹, b_p and the range of its couplings.
    type PointSystem = (Matrix3<f64>, Vector3<f64>, usize, usize);
    let mut point_sys: Vec<Option<PointSystem>> = Vec::with_capacity(points.len());
    for _ in 0..iterations {
        stats.iterations += 1;
        blocks.iter_mut().for_each(|b| *b = Matrix6::zeros());
        rhs_blocks
            .iter_mut()
            .for_each(|b| *b = nalgebra::Vector6::zeros());
        point_sys.clear();
        couplings.clear();
        for (j, idx) in by_point.iter().enumerate() {
            if idx.len() < 2 {
                point_sys.push(None);
                continue;
            }
            let x = points[j];
            let mut hpp = Matrix3::<f64>::zeros();
            let mut bp = Vector3::<f64>::zeros();
            let start = couplings.len();
            for &i in idx {
                let o = &obs[i];
                let pose = &poses[o.frame];
                let p = pose.transform_point(&x.into()).coords;
                let Some(r) = residual(g, &p, &o.obs) else {
                    continue;
                };
                let w = huber_diagonal(&r, huber);
                let jp = stereo_jacobian(g, &p);
                let jx = jp * pose.rotation.to_rotation_matrix().matrix();
                let wjx = Matrix3::from_fn(|a, b| w[a] * jx[(a, b)]);
                hpp += jx.transpose() * wjx;
                bp += wjx.transpose() * r;
                if o.frame >= fixed {
                    let k = o.frame - fixed;
                    let jxi: Matrix3x6<f64> = jp * d_point_d_xi(&p);
                    let wjxi = Matrix3x6::from_fn(|a, b| w[a] * jxi[(a, b)]);
                    blocks[k * free + k] += jxi.transpose() * wjxi;
                    rhs_blocks[k] += wjxi.transpose() * r;
                    couplings.push((k, jxi.transpose() * wjx));
                }
            }
            let end = couplings.len();
            // Damped like the cameras, so that a point seen edge-on cannot blow up.
            let hpp_d = hpp + Matrix3::from_diagonal(&hpp.diagonal()) * lambda;
            let Some(hinv) = hpp_d.try_inverse() else {
                couplings.truncate(start);
                point_sys.push(None);
                continue;
            };
            // Schur complement: S -= H_kp H_pp⁻¹ H_lpᵀ, rhs -= H_kp H_pp⁻¹ b_p (the upper
            // block triangle; mirrored below).
            for a in start..end {
                let (k, hkp) = couplings[a];
                let gk = hkp * hinv;
                rhs_blocks[k] -= gk * bp;
                for (b, &(l, hlp)) in couplings.iter().enumerate().take(end).skip(a) {
                    let blk = gk * hlp.transpose();
                    if k < l {
                        blocks[k * free + l] -= blk;
                    } else if l < k {
                        blocks[l * free + k] -= blk.transpose();
                    } else if a == b {
                        blocks[k * free + k] -= blk;
                    } else {
                        // Two observations from one keyframe: both orders of the pair.
                        blocks[k * free + k] -= blk + blk.transpose();
                    }
                }
            }
            point_sys.push(Some((hinv, bp, start, end)));
        }
        // The relative-motion edges: ∂r/∂ξ_b = I, ∂r/∂ξ_a = -Ad(T_b T_a⁻¹) (first order).
        for e in pb.edges {
            let r = edge_residual(e, poses);
            let ja = -adjoint(&(poses[e.b] * poses[e.a].inverse()));
            let terms = [(e.a, ja), (e.b, Matrix6::identity())];
            for (i, &(pi, ji)) in terms.iter().enumerate() {
                if pi < fixed {
                    continue;
                }
                let ki = pi - fixed;
                rhs_blocks[ki] += ji.transpose() * e.information * r;
                for &(pj, jj) in &terms[i..] {
                    if pj < fixed {
                        continue;
                    }
                    let kj = pj - fixed;
                    let blk = ji.transpose() * e.information * jj;
                    if ki < kj {
                        blocks[ki * free + kj] += blk;
                    } else if kj < ki {
                        blocks[kj * free + ki] += blk.transpose();
                    } else {
                        blocks[ki * free + ki] += blk;
                    }
                }
            }
        }
        let mut s = DMatrix::<f64>::zeros(dim, dim);
        let mut rhs = DVector::<f64>::zeros(dim);
        for k in 0..free {
            rhs.fixed_rows_mut::<6>(6 * k).copy_from(&rhs_blocks[k]);
            for l in k..free {
                let b = &blocks[k * free + l];
                s.fixed_view_mut::<6, 6>(6 * k, 6 * l).copy_from(b);
                if l != k {
                    s.fixed_view_mut::<6, 6>(6 * l, 6 * k)
                        .copy_from(&b.transpose());
                }
            }
        }
        for d in 0..dim {
            s[(d, d)] += lambda * s[(d, d)].max(1e-9);
        }
        let Some(chol) = s.cholesky() else {
            lambda *= 10.0;
            continue;
        };
        let dc = chol.solve(&(-&rhs));
        if dc.iter().any(|v| !v.is_finite()) {
            break;
        }
        // Trial step.
        let mut new_poses = poses.to_vec();
        for k in 0..free {
            let d = dc.fixed_rows::<6>(6 * k);
            new_poses[fixed + k] = left_perturbed(&poses[fixed + k], d.as_slice());
        }
        let mut new_points = points.to_vec();
        for (j, sys) in point_sys.iter().enumerate() {
            let Some((hinv, bp, start, end)) = sys else {
                continue;
            };
            let mut acc = *bp;
            for &(k, hkp) in &couplings[*start..*end] {
                acc += hkp.transpose() * dc.fixed_rows::<6>(6 * k);
            }
            let dx = -(hinv * acc);
            if dx.iter().all(|v| v.is_finite()) {
                new_points[j] += dx;
            }
        }
        let (c1, _) = cost(pb, &new_poses, &new_points);
        if c1 < cur_cost {
            poses.copy_from_slice(&new_poses);
            points.copy_from_slice(&new_points);
            let gain = cur_cost - c1;
            cur_cost = c1;
            lambda = (lambda * 0.3).max(1e-9);
            if gain < 1e-6 * cur_cost.max(1e-12) {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e4 {
                break;
            }
        }
    }
    stats.final_cost = cur_cost;
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rng::SplitMix64;
    use crate::geometry::pose::{iso_from_rt, so3_exp};
    use crate::geometry::triangulate::project_stereo;

    fn geometry() -> RectifiedStereo {
        RectifiedStereo::kitti_like()
    }

    /// The robust residual variance the odometry edges are scaled by: Gaussian pixel noise
    /// of σ = 0.2 px (Box-Muller) on exact poses and points gives σ² within 10 % (measured
    /// 0.0410 for 0.04), and an outlier tenth of the observations 20 px off moves it by less
    /// than 25 % (measured +8 %).
    #[test]
    fn residual_variance_is_the_pixel_noise_and_ignores_outliers() {
        let g = geometry();
        let mut rng = SplitMix64::new(11);
        let poses = [Isometry3::identity()];
        let pts: Vec<Vector3<f64>> = (0..1500)
            .map(|_| {
                Vector3::new(
                    -8.0 + 16.0 * rng.uniform(),
                    -2.0 + 3.0 * rng.uniform(),
                    6.0 + 30.0 * rng.uniform(),
                )
            })
            .collect();
        let gauss = |r: &mut SplitMix64| {
            let (a, b) = (r.uniform().max(1e-12), r.uniform());
            0.2 * (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let mut obs: Vec<WindowObs> = pts
            .iter()
            .enumerate()
            .filter_map(|(j, x)| {
                let s = project_stereo(&g, x)?;
                Some(WindowObs {
                    frame: 0,
                    point: j,
                    obs: StereoObs {
                        u: s[0],
                        v: s[1],
                        ur: s[2],
                    },
                })
            })
            .collect();
        for o in obs.iter_mut() {
            o.obs.u += gauss(&mut rng);
            o.obs.v += gauss(&mut rng);
            o.obs.ur += gauss(&mut rng);
        }
        let v = residual_variance(&g, &obs, &poses, &pts).unwrap();
        assert!((v / 0.04 - 1.0).abs() < 0.1, "{v}");
        for o in obs.iter_mut().step_by(10) {
            o.obs.u += 20.0;
        }
        let w = residual_variance(&g, &obs, &poses, &pts).unwrap();
        assert!((w / v - 1.0).abs() < 0.25, "{v} -> {w}");
        assert!(residual_variance(&g, &[], &poses, &pts).is_none());
    }

    /// Five keyframes driving forward and turning, 300 points seen by several of them, the
    /// observations exact up to 0.1 px of noise; the poses started 1 % and 0.2° off. The
    /// refined poses come back to within a few millimetres and thousandths of a degree.
    #[test]
    fn recovers_perturbed_poses() {
        let g = geometry();
        let mut rng = SplitMix64::new(5);
        let truth: Vec<Isometry3<f64>> = (0..5)
            .map(|k| {
                let yaw = 0.02 * k as f64;
                iso_from_rt(
                    &so3_exp(&Vector3::new(0.0, yaw, 0.0)),
                    &Vector3::new(0.1 * k as f64, 0.0, -(k as f64)),
                )
            })
            .collect();
        let pts: Vec<Vector3<f64>> = (0..300)
            .map(|_| {
                Vector3::new(
                    -15.0 + 30.0 * rng.uniform(),
                    -3.0 + 4.5 * rng.uniform(),
                    8.0 + 40.0 * rng.uniform(),
                )
            })
            .collect();
        let mut obs = Vec::new();
        for (k, t) in truth.iter().enumerate() {
            for (j, x) in pts.iter().enumerate() {
                let p = t.transform_point(&(*x).into()).coords;
                if let Some(s) = project_stereo(&g, &p) {
                    let n = |r: &mut SplitMix64| 0.1 * (r.uniform() - 0.5) * 3.4;
                    obs.push(WindowObs {
                        frame: k,
                        point: j,
                        obs: StereoObs {
                            u: s[0] + n(&mut rng),
                            v: s[1] + n(&mut rng),
                            ur: s[2] + n(&mut rng),
                        },
                    });
                }
            }
        }
        let mut poses: Vec<Isometry3<f64>> = truth
            .iter()
            .enumerate()
            .map(|(k, t)| {
                if k == 0 {
                    *t
                } else {
                    let d = iso_from_rt(
                        &so3_exp(&Vector3::new(0.0, 0.0035 * k as f64, 0.001)),
                        &Vector3::new(0.01 * k as f64, -0.005, 0.01 * k as f64),
                    );
                    d * t
                }
            })
            .collect();
        // Points from the first keyframe's view of them, as the pipeline seeds them.
        let mut points: Vec<Vector3<f64>> = pts
            .iter()
            .map(|x| x + Vector3::new(0.05, -0.03, 0.2))
            .collect();
        let pb = WindowProblem {
            g: &g,
            obs: &obs,
            edges: &[],
            fixed: 1,
            iterations: 20,
            huber: 1.0,
        };
        let st = window_ba(&pb, &mut poses, &mut points);
        assert!(st.final_cost < st.initial_cost * 1e-2, "{st:?}");
        for (p, t) in poses.iter().zip(&truth) {
            let d = p * t.inverse();
            // Measured: within 1.5 mm and 0.001° on this geometry.
            assert!(d.translation.vector.norm() < 5e-3, "{d}");
            assert!(d.rotation.angle().to_degrees() < 5e-3, "{d}");
        }
    }

    /// With every pose fixed nothing moves.
    #[test]
    fn all_fixed_is_a_no_op() {
        let g = geometry();
        let mut poses = vec![Isometry3::identity(); 2];
        let mut points = vec![Vector3::new(0.0, 0.0, 10.0)];
        let obs = [WindowObs {
            frame: 1,
            point: 0,
            obs: StereoObs {
                u: 601.0,
                v: 180.0,
                ur: 566.0,
            },
        }];
        let pb = WindowProblem {
            g: &g,
            obs: &obs,
            edges: &[],
            fixed: 2,
            iterations: 10,
            huber: 1.0,
        };
        let st = window_ba(&pb, &mut poses, &mut points);
        assert_eq!(st.iterations, 0);
        assert_eq!(points[0], Vector3::new(0.0, 0.0, 10.0));
    }
}
