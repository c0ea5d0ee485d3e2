use super::response::*;
use super::select::*;
use super::*;

#[test]
fn bucket_axes_give_the_bucket_of_every_pixel() {
    for (size, w, h) in [
        (0, 9, 7),
        (1, 5, 4),
        (50, 1226, 370),
        (90, 1392, 1040),
        (64, 64, 65),
    ] {
        let b = Buckets::new(size, w, h);
        let (mut cols, mut rows) = (Vec::new(), Vec::new());
        b.fill_axes(w, h, &mut cols, &mut rows);
        assert_eq!((cols.len(), rows.len()), (w, h));
        for (y, row) in rows.iter().enumerate() {
            for (x, col) in cols.iter().enumerate() {
                let got = (row + col) as usize;
                assert_eq!(got, b.of(x as f32, y as f32), "size {size}, ({x}, {y})");
            }
        }
    }
}

#[test]
fn key_sort_gives_the_comparison_order() {
    // Few distinct responses (many ties, settled by row then column), and one list with
    // a non-positive response that must take the comparison sort.
    let mut rng = crate::base::rng::SplitMix64::new(11);
    let mut next = move |n: u64| rng.below(n as usize) as u32;
    let (w, h) = (640u32, 200u32);
    for negative in [false, true] {
        let mut corners: Vec<Corner> = (0..3000)
            .map(|_| {
                let (ix, iy) = (next(w as u64), next(h as u64));
                Corner {
                    ix,
                    iy,
                    x: ix as f32,
                    y: iy as f32,
                    response: 1.0 + next(40) as f32 * 0.25,
                }
            })
            .collect();
        if negative {
            corners[17].response = -3.0;
        }
        let mut want = corners.clone();
        want.sort_unstable_by(strongest_first);
        let mut keys = Vec::new();
        sort_strongest_first(&mut corners, &mut keys, w as usize);
        assert_eq!(corners, want, "negative: {negative}");
    }
}
use crate::base::image::GrayImage;

/// Anti-aliased checkerboard with squares of `s` px and the grid origin at (ox, oy).
fn checkerboard(w: usize, h: usize, s: f64, ox: f64, oy: f64) -> GrayImage {
    let mut img = GrayImage::new(w, h);
    let n = 8;
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for sy in 0..n {
                for sx in 0..n {
                    let px = x as f64 - 0.5 + (sx as f64 + 0.5) / n as f64 - ox;
                    let py = y as f64 - 0.5 + (sy as f64 + 0.5) / n as f64 - oy;
                    let c = ((px / s).floor() as i64 + (py / s).floor() as i64).rem_euclid(2);
                    acc += if c == 0 { 40.0 } else { 210.0 };
                }
            }
            img.set(x, y, (acc / (n * n) as f64).round() as u8);
        }
    }
    img
}

/// A `w` x `h` image of hashed pixel indices (Knuth's multiplier, shifted right by `shift`):
/// texture with no structure.
fn hashed(w: usize, h: usize, shift: u32) -> GrayImage {
    let mut img = GrayImage::new(w, h);
    for (i, v) in img.data.iter_mut().enumerate() {
        *v = ((i * 2654435761) >> shift) as u8;
    }
    img
}

#[test]
fn finds_checkerboard_corners_subpixel() {
    let (s, ox, oy) = (16.0, 4.3, 7.7);
    let img = checkerboard(160, 120, s, ox, oy);
    let params = HarrisParams {
        bucket_size: Some(0),
        max_corners: 200,
        ..Default::default()
    };
    let corners = harris_corners(&img.view().unwrap(), &params).unwrap();
    let mut matched = 0;
    let mut worst: f32 = 0.0;
    for i in 1..9 {
        for j in 1..7 {
            let (tx, ty) = ((ox + i as f64 * s) as f32, (oy + j as f64 * s) as f32);
            if tx < 10.0 || ty < 10.0 || tx > 150.0 || ty > 110.0 {
                continue;
            }
            let best = corners
                .iter()
                .map(|c| ((c.x - tx).powi(2) + (c.y - ty).powi(2)).sqrt())
                .fold(f32::MAX, f32::min);
            worst = worst.max(best);
            matched += 1;
        }
    }
    assert!(matched >= 30, "only {matched} inner corners checked");
    // Measured: worst error about 0.02 px; the requirement is 0.1 px.
    assert!(worst < 0.1, "worst corner error {worst} px");
}

#[test]
fn half_resolution_maps_corners_back() {
    let (sq, ox, oy) = (16.0, 4.3, 7.7);
    let img = checkerboard(160, 120, sq, ox, oy);
    let params = HarrisParams {
        bucket_size: Some(0),
        max_corners: 200,
        half_resolution: true,
        ..Default::default()
    };
    let corners = harris_corners(&img.view().unwrap(), &params).unwrap();
    assert!(corners.len() >= 20, "{}", corners.len());
    // Every anchor lies within ~1 px of a true grid corner (the anchor need not be exact:
    // matching refines the anchor pixel's correspondence, not the corner).
    for c in &corners {
        let (gx, gy) = ((c.ix as f64 - ox) / sq, (c.iy as f64 - oy) / sq);
        let d = ((gx - gx.round()).abs().max((gy - gy.round()).abs())) * sq;
        assert!(
            d <= 1.6,
            "anchor ({}, {}) is {d} px from a grid corner",
            c.ix,
            c.iy
        );
    }
}

#[test]
fn flat_image_has_no_corners() {
    let img = GrayImage::from_vec(vec![128; 64 * 64], 64, 64).unwrap();
    assert!(
        harris_corners(&img.view().unwrap(), &HarrisParams::default())
            .unwrap()
            .is_empty()
    );
}

#[test]
fn bucketing_limits_per_cell() {
    let img = checkerboard(200, 200, 8.0, 0.0, 0.0);
    let params = HarrisParams {
        bucket_size: Some(50),
        max_per_bucket: 2,
        ..Default::default()
    };
    let corners = harris_corners(&img.view().unwrap(), &params).unwrap();
    let mut counts = std::collections::HashMap::new();
    for c in &corners {
        *counts.entry((c.ix / 50, c.iy / 50)).or_insert(0) += 1;
    }
    assert!(counts.values().all(|&n| n <= 2));
    assert!(counts.len() >= 12, "corners should spread over the buckets");
}

#[test]
fn rejects_bad_params() {
    assert!(HarrisDetector::new(HarrisParams {
        k: 0.0,
        ..Default::default()
    })
    .is_err());
    assert!(HarrisDetector::new(HarrisParams {
        max_corners: 0,
        ..Default::default()
    })
    .is_err());
}

#[test]
fn sobel_into_is_the_3x3_sobel_with_a_zero_border() {
    let (w, h) = (23usize, 9usize);
    let img = hashed(w, h, 13);
    let v = img.view().unwrap();
    let (mut gx, mut gy) = (ImageF32::default(), ImageF32::default());
    sobel_into(&v, &mut gx, &mut gy);
    let p = |x: usize, y: usize| v.get(x, y) as f32;
    for y in 0..h {
        for x in 0..w {
            let (ex, ey) = if x == 0 || y == 0 || x + 1 == w || y + 1 == h {
                (0.0, 0.0)
            } else {
                (
                    (p(x + 1, y - 1) - p(x - 1, y - 1)
                        + 2.0 * (p(x + 1, y) - p(x - 1, y))
                        + p(x + 1, y + 1)
                        - p(x - 1, y + 1))
                        / 8.0,
                    (p(x - 1, y + 1) - p(x - 1, y - 1)
                        + 2.0 * (p(x, y + 1) - p(x, y - 1))
                        + p(x + 1, y + 1)
                        - p(x + 1, y - 1))
                        / 8.0,
                )
            };
            assert_eq!((gx.get(x, y), gy.get(x, y)), (ex, ey), "({x}, {y})");
        }
    }
}

#[test]
fn fused_and_baseline_tensor_builds_agree() {
    // The dispatched kernel (AVX2 + FMA on this machine) against the baseline build of the
    // same code (software fmaf there): mul_add is correctly rounded on both, so the
    // responses are equal bit for bit.
    let (w, h) = (131usize, 41usize);
    let img = hashed(w, h, 9);
    let v = img.view().unwrap();
    let kernel = crate::features::preprocess::gaussian_kernel(1.3);
    let (mut a, mut b) = (vec![0.0f32; w * h], vec![0.0f32; w * h]);
    let mut s1 = (Vec::new(), Vec::new(), Vec::new());
    let mut s2 = (Vec::new(), Vec::new(), Vec::new());
    tensor_response(
        &v,
        &kernel,
        0.04,
        0,
        (&mut s1.0, &mut s1.1, &mut s1.2),
        &mut a,
    );
    tensor_response_impl(
        &v,
        &kernel,
        0.04,
        0,
        (&mut s2.0, &mut s2.1, &mut s2.2),
        &mut b,
    );
    assert!(a.iter().any(|&r| r != 0.0));
    assert_eq!(a, b);
}

#[test]
fn banded_response_on_a_pool_equals_the_single_thread_one() {
    let (w, h) = (173usize, 97usize);
    let mut img = crate::base::image::GrayImage::new(w, h);
    let mut seed = 3u64;
    for v in img.data.iter_mut() {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        *v = (seed >> 56) as u8;
    }
    let v = img.view().unwrap();
    let mut one = HarrisDetector::new(HarrisParams::default()).unwrap();
    let c1 = one.detect(&v);
    for threads in [2, 3] {
        let pool = crate::base::par::Workers::new(threads).unwrap();
        let mut many = HarrisDetector::new(HarrisParams::default()).unwrap();
        let mut c2 = Vec::new();
        many.detect_into_in(Some(&pool), &v, &mut c2);
        assert_eq!(
            one.response().data,
            many.response().data,
            "{threads} threads"
        );
        assert_eq!(c1, c2);
    }
}
