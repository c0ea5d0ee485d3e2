//! Multi-scale corners: Harris corners detected on every level of an image pyramid whose
//! levels are √2 apart, each described by the patch around it on its own level (the
//! multi-scale corners of Brown, Szeliski & Winder, CVPR 2005, "Multi-image matching using
//! multi-scale oriented patches", without their orientation: a rectified pair's rows stay
//! level between frames). A corner seen 1.4x or 2x larger in another image is detected
//! there one or two levels coarser, where its patch holds the same detail, so descriptors
//! match across a scale change that single-scale Harris does not repeat over.
//!
//! Level k is the image shrunk by s_k = 2^(k/2): even levels by 2x2 averaging of the level
//! two below, odd ones resampled by 1/√2 from the level below after a [1 2 1] blur. With
//! pixel (0, 0) the centre of the top-left pixel, a level-k pixel x maps to the full-resolution
//! (x + 0.5)·s_k − 0.5.

use crate::base::error::Result;
use crate::base::image::{bilinear, GrayImage, ImageView};
use crate::base::range::{check_fields, field, FieldRange, Range};
use crate::features::harris::{downsample2_into, Corner, HarrisDetector, HarrisParams};
use crate::features::temporal::patch_descriptor;
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};

/// Parameters of the multi-scale corners and of their use when a frame has no usable motion
/// prior (the first pair, after a loss, or when the prediction missed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, DocumentedFields)]
#[serde(default, deny_unknown_fields)]
#[non_exhaustive]
pub struct ScaleSpaceParams {
    /// Match multi-scale corners when every other measurement of a frame failed, for one more
    /// rough motion to track from (off: the estimator without them, bit for bit).
    pub enabled: bool,
    /// Pyramid levels, √2 apart (level 0 the image itself): 5 reach a quarter of the size.
    pub levels: usize,
    /// Largest difference of level between two matched corners: 2 matches a corner grown or
    /// shrunk up to 2x (and a little beyond, between levels).
    pub max_level_step: usize,
}

impl Default for ScaleSpaceParams {
    fn default() -> Self {
        Self {
            enabled: true,
            levels: 5,
            max_level_step: 2,
        }
    }
}

impl ScaleSpaceParams {
    /// Every field's documented range (`docs/parameters.md`), checked by `validate`.
    pub const RANGES: &'static [FieldRange] = &[
        field("scale_space.enabled", Range::Bool, ""),
        field("scale_space.levels", Range::int(1, 9), "levels"),
        field("scale_space.max_level_step", Range::int(0, 8), "levels"),
    ];

    /// Checks every field against its range; the error names the field.
    pub fn validate(&self) -> Result<()> {
        check_fields(self, Self::RANGES)
    }
}

/// The shrink factor of pyramid level `k`: 2^(k/2).
#[inline]
pub fn level_scale(k: usize) -> f32 {
    std::f32::consts::SQRT_2.powi(k as i32)
}

/// A level-`k` coordinate in full-resolution pixels.
#[inline]
pub fn to_full(x: f32, k: usize) -> f32 {
    (x + 0.5) * level_scale(k) - 0.5
}

/// `img` shrunk by √2 into `out` (size ⌊w/√2⌋ x ⌊h/√2⌋), blurred by [1 2 1] in both directions
/// first (into `blur`) so that the resampling does not alias.
pub fn shrink_sqrt2_into(img: &ImageView<'_>, blur: &mut GrayImage, out: &mut GrayImage) {
    let (w, h) = (img.width(), img.height());
    blur.resize(w, h);
    if w < 3 || h < 3 {
        out.resize(0, 0);
        return;
    }
    // Separable [1 2 1] / 4 with the border pixels repeated.
    let mut row = vec![0u16; w];
    for y in 0..h {
        let (a, b, c) = (
            img.row(y.saturating_sub(1)),
            img.row(y),
            img.row((y + 1).min(h - 1)),
        );
        for x in 0..w {
            row[x] = a[x] as u16 + 2 * b[x] as u16 + c[x] as u16;
        }
        let o = &mut blur.as_mut_slice()[y * w..(y + 1) * w];
        for x in 0..w {
            let (l, r) = (row[x.saturating_sub(1)], row[(x + 1).min(w - 1)]);
            o[x] = ((l as u32 + 2 * row[x] as u32 + r as u32 + 8) / 16) as u8;
        }
    }
    let s = std::f32::consts::SQRT_2;
    let (ow, oh) = ((w as f32 / s) as usize, (h as f32 / s) as usize);
    out.resize(ow, oh);
    let Ok(bv) = blur.view() else {
        out.resize(0, 0);
        return;
    };
    let max = ((w - 1) as f32, (h - 1) as f32);
    for y in 0..oh {
        let sy = ((y as f32 + 0.5) * s - 0.5).clamp(0.0, max.1);
        for x in 0..ow {
            let sx = ((x as f32 + 0.5) * s - 0.5).clamp(0.0, max.0);
            let v = bilinear(&bv, sx, sy).unwrap_or(0.0);
            out.set(x, y, (v + 0.5) as u8);
        }
    }
}

/// An image pyramid with levels √2 apart (level 0 a copy of the image).
#[derive(Debug, Clone, Default)]
pub struct Pyramid {
    levels: Vec<GrayImage>,
    blur: GrayImage,
}

impl Pyramid {
    /// Builds `n` levels of `img` (fewer when a level would be smaller than 16 px a side).
    pub fn build(&mut self, img: &ImageView<'_>, n: usize) -> Result<()> {
        self.levels.resize_with(n.max(1), GrayImage::default);
        img.copy_into(&mut self.levels[0]);
        let mut built = 1;
        for k in 1..n {
            let (done, rest) = self.levels.split_at_mut(k);
            let out = &mut rest[0];
            if k % 2 == 0 {
                downsample2_into(&done[k - 2].view()?, out);
            } else {
                shrink_sqrt2_into(&done[k - 1].view()?, &mut self.blur, out);
            }
            if out.width() < 16 || out.height() < 16 {
                break;
            }
            built += 1;
        }
        self.levels.truncate(built);
        Ok(())
    }

    /// The levels built, finest first.
    pub fn levels(&self) -> &[GrayImage] {
        &self.levels
    }
}

/// A corner of one pyramid level, in that level's pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelCorner {
    /// The level (0 = full resolution).
    pub level: usize,
    /// The corner on its level.
    pub corner: Corner,
}

/// Detects Harris corners on every level of a pyramid: on level k with the bucket count and
/// corner budget of `params` divided by 2^k (the level's share of the pixels), so that every
/// level spreads its corners over the whole image.
#[derive(Debug, Clone, Default)]
pub struct ScaleSpaceDetector {
    detectors: Vec<HarrisDetector>,
    corners: Vec<Corner>,
}

impl ScaleSpaceDetector {
    /// A detector for `levels` levels with the (validated) single-scale `params`.
    pub fn new(params: &HarrisParams, levels: usize) -> Self {
        let detectors = (0..levels)
            .map(|k| {
                let share = 1usize << k;
                HarrisDetector::with_valid(HarrisParams {
                    bucket_size: None,
                    buckets: (params.buckets / share).max(8),
                    max_corners: (params.max_corners / share).max(32),
                    half_resolution: false,
                    ..*params
                })
            })
            .collect();
        Self {
            detectors,
            corners: Vec::new(),
        }
    }

    /// The corners of every level of `pyramid`, appended to `out`, coarsest level last.
    pub fn detect_into(&mut self, pyramid: &Pyramid, out: &mut Vec<LevelCorner>) -> Result<()> {
        for (k, (det, img)) in self.detectors.iter_mut().zip(pyramid.levels()).enumerate() {
            self.corners.clear();
            det.detect_into(&img.view()?, &mut self.corners);
            out.extend(
                self.corners
                    .iter()
                    .map(|&corner| LevelCorner { level: k, corner }),
            );
        }
        Ok(())
    }
}

/// The zero-mean, unit-norm (2r+1)² descriptor of `c` on its level of `pyramid`, into `out`;
/// false when the patch leaves the level or is flat.
pub fn level_descriptor(pyramid: &Pyramid, c: &LevelCorner, r: usize, out: &mut [f32]) -> bool {
    let Some(img) = pyramid.levels().get(c.level) else {
        return false;
    };
    let Ok(v) = img.view() else {
        return false;
    };
    patch_descriptor(&v, c.corner.ix as usize, c.corner.iy as usize, r, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth blob pattern: Harris finds its corners at any scale.
    fn pattern(w: usize, h: usize, period: f32) -> GrayImage {
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (a, b) = (x as f32 / period, y as f32 / period);
                let v = 128.0 + 60.0 * (a.sin() * b.cos()) + 40.0 * ((0.7 * a + 1.3 * b).sin());
                img.set(x, y, v.clamp(0.0, 255.0) as u8);
            }
        }
        img
    }

    #[test]
    fn levels_are_sqrt2_apart() {
        let img = pattern(400, 300, 9.0);
        let mut p = Pyramid::default();
        p.build(&img.view().unwrap(), 5).unwrap();
        let sizes: Vec<(usize, usize)> =
            p.levels().iter().map(|l| (l.width(), l.height())).collect();
        assert_eq!(
            sizes,
            vec![(400, 300), (282, 212), (200, 150), (141, 106), (100, 75)]
        );
    }

    #[test]
    fn a_resampled_level_keeps_the_pixels_in_place() {
        // A vertical step edge at full-resolution column 100.5 lands on level 1 at
        // (100.5 + 0.5) / √2 - 0.5 = 70.9.
        let mut img = GrayImage::new(200, 40);
        for y in 0..40 {
            for x in 101..200 {
                img.set(x, y, 200);
            }
        }
        let (mut blur, mut out) = (GrayImage::default(), GrayImage::default());
        shrink_sqrt2_into(&img.view().unwrap(), &mut blur, &mut out);
        // The column where the level crosses mid-grey, by linear interpolation.
        let row: Vec<f32> = (0..out.width()).map(|x| out.get(x, 20) as f32).collect();
        let i = row.iter().position(|&v| v >= 100.0).unwrap();
        let edge = (i - 1) as f32 + (100.0 - row[i - 1]) / (row[i] - row[i - 1]);
        assert!((edge - 70.9).abs() < 0.15, "edge at {edge}");
        assert!((to_full(edge, 1) - 100.5).abs() < 0.25);
    }

    #[test]
    fn a_corner_of_a_grown_image_is_found_one_level_coarser() {
        // The same pattern rendered √2 larger: its level-1 corners are the original's level-0
        // corners (in full-resolution pixels, divided by √2).
        let small = pattern(300, 220, 6.0);
        let big = pattern(424, 311, 6.0 * std::f32::consts::SQRT_2);
        let hp = HarrisParams::default();
        let (mut ps, mut pb) = (Pyramid::default(), Pyramid::default());
        ps.build(&small.view().unwrap(), 3).unwrap();
        pb.build(&big.view().unwrap(), 3).unwrap();
        let mut det = ScaleSpaceDetector::new(&hp, 3);
        let (mut cs, mut cb) = (Vec::new(), Vec::new());
        det.detect_into(&ps, &mut cs).unwrap();
        det.detect_into(&pb, &mut cb).unwrap();
        let at = |v: &[LevelCorner], k: usize| -> Vec<(f32, f32)> {
            v.iter()
                .filter(|c| c.level == k)
                .map(|c| (to_full(c.corner.x, k), to_full(c.corner.y, k)))
                .collect()
        };
        let s0 = at(&cs, 0);
        let s = std::f32::consts::SQRT_2;
        // How many of the small image's level-0 corners the big one has at level `k` (in the
        // small image's pixels, within 1 px).
        let repeated_at = |k: usize| {
            let b = at(&cb, k);
            s0.iter()
                .filter(|&&(x, y)| {
                    b.iter()
                        .any(|&(bx, by)| (bx / s - x).hypot(by / s - y) < 1.0)
                })
                .count()
        };
        let (repeated, single) = (repeated_at(1), repeated_at(0));
        assert!(s0.len() > 50, "{} corners", s0.len());
        // Measured: 249 of 370 (67 %); the grown image's own level-0 corners: 188 (51 %).
        assert!(
            repeated as f64 > 0.55 * s0.len() as f64,
            "{repeated} of {}",
            s0.len()
        );
        assert!(repeated > single, "{repeated} vs {single}");
    }
}
