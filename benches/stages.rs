//! Criterion benches of each stage and of the whole frame. Inputs are rendered by the project's
//! synthetic renderer (paper rig, 1392x1040) or read from the KITTI subset when present
//! ($STEREOVO_KITTI_DIR or ../shared/data/...). Report ratios, not lone milliseconds.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::Isometry3;
use stereovo::base::image::{load_gray, GrayImage};
use stereovo::features::harris::{HarrisDetector, HarrisParams};
use stereovo::features::ncc::{StereoMatcher, StereoParams};
use stereovo::features::scale_space::{Pyramid, ScaleSpaceDetector, ScaleSpaceParams};
use stereovo::geometry::pose::iso_from_rt;
use stereovo::geometry::triangulate::{project_stereo, triangulate};
use stereovo::geometry::{Correspondence, StereoObs};
use stereovo::io::calib::load_rig;
use stereovo::motion::{estimate_motion, MotionParams};
use stereovo::rectify::Rectifier;
use stereovo::synth::{paper_mounts, paper_rig, paper_scene, render_sequence, RenderParams};
use stereovo::RectifiedStereo;
use stereovo::{Params, StereoOdometry};

fn kitti_dir() -> Option<PathBuf> {
    let d = std::env::var("STEREOVO_KITTI_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../shared/data/kitti_odometry/KITTI_sequence_1")
        });
    d.join("calib.txt").exists().then_some(d)
}

fn paper_pair() -> (GrayImage, GrayImage) {
    let (t_rl, _) = paper_mounts();
    let seq = render_sequence(
        &paper_scene(),
        &paper_rig(),
        &t_rl,
        &[Isometry3::identity()],
        &RenderParams {
            supersample: 1,
            ..Default::default()
        },
    );
    (seq.left[0].clone(), seq.right[0].clone())
}

fn kitti_pair(i: usize) -> Option<(GrayImage, GrayImage)> {
    let d = kitti_dir()?;
    Some((
        load_gray(&d.join(format!("image_l/{i:06}.png"))).ok()?,
        load_gray(&d.join(format!("image_r/{i:06}.png"))).ok()?,
    ))
}

fn bench_harris(c: &mut Criterion) {
    let mut g = c.benchmark_group("harris_response_nms");
    let (paper_l, _) = paper_pair();
    let mut imgs = vec![("1392x1040", paper_l)];
    if let Some((l, _)) = kitti_pair(0) {
        imgs.push(("1226x370", l));
    }
    for (name, img) in &imgs {
        let mut det = HarrisDetector::new(HarrisParams::default()).unwrap();
        let mut out = Vec::new();
        let v = img.view().unwrap();
        g.bench_function(*name, |b| {
            b.iter(|| det.detect_into(black_box(&v), &mut out))
        });
    }
    g.finish();
}

/// The multi-scale corners of one image (the pyramid and Harris on each of its levels), run
/// only when a frame has no usable prior: against `harris_response_nms` of the same image.
fn bench_scale_space(c: &mut Criterion) {
    let mut g = c.benchmark_group("scale_space_pyramid_detect");
    let (paper_l, _) = paper_pair();
    let mut imgs = vec![("1392x1040", paper_l)];
    if let Some((l, _)) = kitti_pair(0) {
        imgs.push(("1226x370", l));
    }
    let levels = ScaleSpaceParams::default().levels;
    for (name, img) in &imgs {
        let mut det = ScaleSpaceDetector::new(&HarrisParams::default(), levels);
        let (mut pyr, mut out) = (Pyramid::default(), Vec::new());
        let v = img.view().unwrap();
        g.bench_function(*name, |b| {
            b.iter(|| {
                out.clear();
                pyr.build(black_box(&v), levels).unwrap();
                det.detect_into(&pyr, &mut out).unwrap();
            })
        });
    }
    g.finish();
}

/// NCC along the rows for N corners: KITTI with its derived range (354 px), and the paper's
/// rectified 1392x1040 pair with its 914 px.
fn bench_stereo(c: &mut Criterion) {
    let (pl, pr) = paper_pair();
    let rect = Rectifier::new(&paper_rig()).unwrap();
    let (mut ol, mut or) = (GrayImage::default(), GrayImage::default());
    rect.rectify_into(&pl.view().unwrap(), &pr.view().unwrap(), &mut ol, &mut or)
        .unwrap();
    let mut pairs = vec![("ncc_stereo_paper_914px", ol, or, 914)];
    if let Some((l, r)) = kitti_pair(0) {
        pairs.push(("ncc_stereo_kitti_354px", l, r, 354));
    }
    for (name, l, r, dmax) in &pairs {
        bench_stereo_pair(c, name, l, r, *dmax);
    }
}

fn bench_stereo_pair(c: &mut Criterion, name: &str, l: &GrayImage, r: &GrayImage, dmax: usize) {
    let (lv, rv) = (l.view().unwrap(), r.view().unwrap());
    let mut det = HarrisDetector::new(HarrisParams::default()).unwrap();
    let corners = det.detect(&lv);
    let mut g = c.benchmark_group(name);
    for n in [100usize, 300, 1000] {
        let pts: Vec<_> = corners
            .iter()
            .take(n)
            .map(|c| (c.ix as usize, c.iy as usize))
            .collect();
        let mut sp = StereoParams::default();
        sp.max_disparity = Some(dmax);
        let mut m = StereoMatcher::new(sp).unwrap();
        m.set_images(&lv, &rv);
        g.bench_with_input(BenchmarkId::from_parameter(pts.len()), &pts, |b, pts| {
            b.iter(|| {
                pts.iter()
                    .filter(|&&(x, y)| m.match_point(x, y).is_some())
                    .count()
            })
        });
    }
    g.finish();
}

fn bench_motion(c: &mut Criterion) {
    let g0 = RectifiedStereo {
        fx: 707.0,
        fy: 707.0,
        cx: 601.0,
        cy: 183.0,
        baseline: 0.537,
        width: 1226,
        height: 370,
        disparity_offset: 0.0,
        disparity_curvature: 0.0,
    };
    let truth = iso_from_rt(
        &stereovo::geometry::pose::so3_exp(&nalgebra::Vector3::new(0.001, 0.01, 0.0)),
        &nalgebra::Vector3::new(0.02, 0.0, -1.2),
    );
    let mut grp = c.benchmark_group("quest_ransac_refine");
    for n in [100usize, 300, 1000] {
        let mut corrs = Vec::new();
        let mut s = 1u64;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        while corrs.len() < n {
            let p = nalgebra::Vector3::new((u() - 0.5) * 30.0, (u() - 0.5) * 5.0, 5.0 + 40.0 * u());
            let q = truth.transform_point(&p.into()).coords;
            let (Some(a), Some(b)) = (project_stereo(&g0, &p), project_stereo(&g0, &q)) else {
                continue;
            };
            let outlier = corrs.len() % 5 == 0;
            let ro = StereoObs {
                u: a[0],
                v: a[1],
                ur: a[2],
            };
            let co = StereoObs {
                u: b[0] + if outlier { 20.0 } else { 0.1 * (u() - 0.5) },
                v: b[1],
                ur: b[2],
            };
            let (Some(pr), Some(pc)) = (
                triangulate(&g0, ro.u, ro.v, ro.u - ro.ur),
                triangulate(&g0, co.u, co.v, co.u - co.ur),
            ) else {
                continue;
            };
            corrs.push(Correspondence {
                ref_obs: ro,
                cur_obs: co,
                p_ref: pr,
                p_cur: pc,
            });
        }
        grp.bench_with_input(BenchmarkId::from_parameter(n), &corrs, |b, corrs| {
            b.iter(|| estimate_motion(&g0, corrs, &MotionParams::default(), None).unwrap())
        });
    }
    grp.finish();
}

fn bench_rectify(c: &mut Criterion) {
    let (l, r) = paper_pair();
    let rect = Rectifier::new(&paper_rig()).unwrap();
    let (mut ol, mut or) = (GrayImage::default(), GrayImage::default());
    let (lv, rv) = (l.view().unwrap(), r.view().unwrap());
    c.bench_function("rectify_warp_pair_1392x1040", |b| {
        b.iter(|| rect.rectify_into(&lv, &rv, &mut ol, &mut or).unwrap())
    });
    // As in a run: each pair new, its pixels not in cache (12 rendered pairs, 35 MB, in turn).
    let seq = stereovo::synth::scenarios::paper_rover(12);
    let rect = Rectifier::new(&seq.rig).unwrap();
    let mut i = 0;
    c.bench_function("rectify_warp_pair_1392x1040_new_frames", |b| {
        b.iter(|| {
            let k = i % seq.left.len();
            i += 1;
            let (l, r) = (seq.left[k].view().unwrap(), seq.right[k].view().unwrap());
            rect.rectify_into(&l, &r, &mut ol, &mut or).unwrap()
        })
    });
}

/// `StereoOdometry::process` per frame over a sequence, one thread and all, frame to frame
/// (`threads_*`: `window.size = 0`) and with the sliding window of the defaults
/// (`window_threads_*`: 6 keyframes; its time per frame is the mean over keyframes and the
/// frames between), and the last without the self-calibration (`selfcal.enabled = false`), its
/// cost beside `window_threads_1`: the sequence is replayed, the odometry reset at each start.
fn bench_sequence(
    c: &mut Criterion,
    group: &str,
    rig: &stereovo::StereoRig,
    frames: &[(GrayImage, GrayImage)],
) {
    let mut g = c.benchmark_group(group);
    for (name, threads, window, selfcal) in [
        ("threads_1", 1, 0, true),
        ("threads_all", 0, 0, true),
        ("window_threads_1", 1, 6, true),
        ("window_threads_all", 0, 6, true),
        ("window_threads_1_no_selfcal", 1, 6, false),
    ] {
        let mut params = Params::default();
        params.threads = threads;
        params.window.size = window;
        params.selfcal.enabled = selfcal;
        let mut vo = StereoOdometry::new(rig, &params).unwrap();
        let mut i = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                let (l, r) = &frames[i % frames.len()];
                if i % frames.len() == 0 {
                    vo.reset();
                }
                i += 1;
                vo.process(&l.view().unwrap(), &r.view().unwrap()).unwrap()
            })
        });
    }
    g.finish();
}

/// The paper's rig: a rendered 1392x1040 toed-in sequence (the rover over gravel towards brick
/// boxes, `scenarios::paper_rover`), rectification warp included, the defaults' derived ranges.
fn bench_paper_frame(c: &mut Criterion) {
    let seq = stereovo::synth::scenarios::paper_rover(12);
    let frames: Vec<_> = seq.left.into_iter().zip(seq.right).collect();
    bench_sequence(c, "stereo_odometry_process_paper_frame", &seq.rig, &frames);
}

fn bench_full_frame(c: &mut Criterion) {
    let Some(d) = kitti_dir() else { return };
    let first = load_gray(&d.join("image_l/000000.png")).unwrap();
    let rig = load_rig(
        &d.join("calib.txt"),
        None,
        Some((first.width(), first.height())),
    )
    .unwrap();
    let frames: Vec<_> = (0..51).filter_map(kitti_pair).collect();
    bench_sequence(c, "stereo_odometry_process_kitti_frame", &rig, &frames);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench_harris, bench_scale_space, bench_stereo, bench_motion, bench_rectify, bench_paper_frame, bench_full_frame
}
criterion_main!(benches);
