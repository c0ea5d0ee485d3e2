//! Harris corners of the rectified left image (Harris & Stephens 1988, as the paper's
//! detector), bucketed over the image, and the choice of which of them to stereo-match: only
//! those in buckets the tracks leave free and away from every track, and, without tracks, one
//! seed corner per bucket first.

use super::frame::StereoFeature;
use crate::base::error::Result;
use crate::base::image::GrayImage;
use crate::base::par::Workers;
use crate::features::harris::{Buckets, Corner, HarrisDetector, HarrisParams};
use crate::features::temporal::GridIndex;
use crate::geometry::RectifiedStereo;

/// The detector with its corners and the buffers of their selection.
#[derive(Debug, Clone)]
pub(super) struct Detect {
    harris: HarrisDetector,
    /// The corners of the last detection, strongest first; after a selection, the ones to
    /// match (seeds first).
    corners: Vec<Corner>,
    /// Corners that are not seeds (scratch of `seeds_first`).
    corners_rest: Vec<Corner>,
    /// Tracked features per bucket, and corners added to it (scratch).
    bucket_count: Vec<usize>,
    bucket_new: Vec<usize>,
    /// The tracks' positions (scratch of `drop_occupied`).
    grid: GridIndex,
    buckets: Buckets,
    params: HarrisParams,
    /// New corners a bucket may take in a frame with tracks (`temporal.new_per_bucket`).
    new_per_bucket: usize,
    width: usize,
    height: usize,
}

impl Detect {
    /// The stage for `params`, already validated by `Params::validate` and resolved for `g`.
    pub(super) fn new(params: HarrisParams, new_per_bucket: usize, g: &RectifiedStereo) -> Self {
        Self {
            // Patches are anchored at integer pixels and LK gives the sub-pixel
            // correspondences, so the detector's own sub-pixel refinement would be unused work.
            harris: HarrisDetector::with_valid(HarrisParams {
                subpixel: false,
                ..params
            }),
            corners: Vec::new(),
            corners_rest: Vec::new(),
            bucket_count: Vec::new(),
            bucket_new: Vec::new(),
            grid: GridIndex::default(),
            buckets: Buckets::new(params.bucket_size_for(g.width, g.height), g.width, g.height),
            params,
            new_per_bucket,
            width: g.width,
            height: g.height,
        }
    }

    /// The detection buckets of the rectified images.
    pub(super) fn buckets(&self) -> Buckets {
        self.buckets
    }

    /// The corners to match, in order.
    pub(super) fn corners(&self) -> &[Corner] {
        &self.corners
    }

    /// Harris corners of the rectified left image: independent of the tracks, so that it can
    /// run beside tracking.
    pub(super) fn detect(&mut self, pool: Option<&Workers>, left: &GrayImage) -> Result<()> {
        self.harris
            .detect_into_in(pool, &left.view()?, &mut self.corners);
        Ok(())
    }

    /// Moves the first corner of every bucket to the front of the corners (the rest keep
    /// their order) and returns how many there are.
    pub(super) fn seeds_first(&mut self) -> usize {
        let buckets = self.buckets;
        // `bucket_new` as scratch: 1 for the buckets that have their seed.
        let seen = &mut self.bucket_new;
        seen.clear();
        seen.resize(buckets.len(), 0);
        let rest = &mut self.corners_rest;
        rest.clear();
        let mut n = 0;
        for i in 0..self.corners.len() {
            let c = self.corners[i];
            let b = buckets.of(c.x, c.y);
            if seen[b] == 0 {
                seen[b] = 1;
                self.corners[n] = c;
                n += 1;
            } else {
                rest.push(c);
            }
        }
        self.corners.truncate(n);
        self.corners.extend_from_slice(rest);
        n
    }

    /// Removes the corners whose bucket the tracks already fill, or that lie within the NMS
    /// radius of a track (the same corner, already followed).
    pub(super) fn drop_occupied(&mut self, tracks: &[StereoFeature]) {
        let hp = self.params;
        let near = hp.nms_radius.max(1) as f32;
        let bucket = self.buckets;
        self.bucket_count.clear();
        self.bucket_count.resize(bucket.len(), 0);
        for f in tracks {
            self.bucket_count[bucket.of(f.obs.u as f32, f.obs.v as f32)] += 1;
        }
        let pos = |j: usize| (tracks[j].obs.u as f32, tracks[j].obs.v as f32);
        self.grid.build(
            (0..tracks.len()).map(pos),
            self.width,
            self.height,
            (4.0 * near).max(8.0),
        );
        self.bucket_new.clear();
        self.bucket_new.resize(bucket.len(), 0);
        let new_cap = self.new_per_bucket;
        let (grid, counts, added) = (&self.grid, &mut self.bucket_count, &mut self.bucket_new);
        self.corners.retain(|c| {
            let b = bucket.of(c.x, c.y);
            if bucket.enabled() && (counts[b] >= hp.max_per_bucket || added[b] >= new_cap) {
                return false;
            }
            let mut close = false;
            grid.for_each_near(c.x, c.y, near, |j| {
                let (x, y) = pos(j);
                close |= (x - c.x).abs() <= near && (y - c.y).abs() <= near;
            });
            if close {
                return false;
            }
            counts[b] += 1;
            added[b] += 1;
            true
        });
    }

    /// Replaces the corners (tests).
    #[cfg(test)]
    pub(super) fn set_corners(&mut self, corners: Vec<Corner>, buckets: Buckets) {
        self.corners = corners;
        self.buckets = buckets;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;

    #[test]
    fn seeds_are_the_first_corner_of_each_bucket() {
        let g = RectifiedStereo {
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 50.0,
            baseline: 1.0,
            width: 100,
            height: 100,
            disparity_offset: 0.0,
            disparity_curvature: 0.0,
        };
        let p = Params::default();
        let mut d = Detect::new(p.resolve(&g).harris, p.temporal.new_per_bucket, &g);
        let corner = |x: f32, y: f32| Corner {
            x,
            y,
            ix: x as u32,
            iy: y as u32,
            response: 1.0,
        };
        let xs = [(1.0, 1.0), (2.0, 2.0), (15.0, 1.0), (3.0, 3.0), (16.0, 2.0)];
        let corners = xs.iter().map(|&(x, y)| corner(x, y)).collect();
        d.set_corners(corners, Buckets::new(10, 100, 100));
        assert_eq!(d.seeds_first(), 2);
        let order: Vec<_> = d.corners().iter().map(|c| (c.x, c.y)).collect();
        assert_eq!(
            order,
            [(1.0, 1.0), (15.0, 1.0), (2.0, 2.0), (3.0, 3.0), (16.0, 2.0)]
        );
    }
}
