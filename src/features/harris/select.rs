//! Which maxima of the response become corners: the non-maximum suppression (a
//! four-neighbour pre-filter, then the exact window test), the corner order (strongest first),
//! and the bucket grid that spreads corners over the image.

use super::Corner;

/// The detector's corner order: strongest first, ties by row then column.
pub(super) fn strongest_first(a: &Corner, b: &Corner) -> std::cmp::Ordering {
    b.response
        .total_cmp(&a.response)
        .then(a.iy.cmp(&b.iy))
        .then(a.ix.cmp(&b.ix))
}

/// Sorts corners by [`strongest_first`]. Candidates above the threshold
/// are positive, and the bits of positive floats order as their values: so each sorts as one
/// integer key (inverted response bits, raster index), which sorts several times faster than
/// the comparison of three fields. The corner is rebuilt from its key (`x`, `y` are the whole
/// pixel before refinement). Anything else (a response that is not positive and finite, an
/// image too large for 32-bit raster indices) takes the comparison sort: the same order.
pub(super) fn sort_strongest_first(corners: &mut [Corner], keys: &mut Vec<u64>, width: usize) {
    let raster = |c: &Corner| (c.iy as u64) * (width as u64) + c.ix as u64;
    let keyed = corners.iter().all(|c| {
        c.response > 0.0
            && c.response.is_finite()
            && raster(c) <= u32::MAX as u64
            && c.x == c.ix as f32
            && c.y == c.iy as f32
    });
    if !keyed || width == 0 {
        corners.sort_unstable_by(strongest_first);
        return;
    }
    keys.clear();
    keys.extend(
        corners
            .iter()
            .map(|c| ((!c.response.to_bits() as u64) << 32) | raster(c)),
    );
    keys.sort_unstable();
    for (c, &k) in corners.iter_mut().zip(keys.iter()) {
        let i = (k & u32::MAX as u64) as usize;
        let (ix, iy) = ((i % width) as u32, (i / width) as u32);
        *c = Corner {
            ix,
            iy,
            x: ix as f32,
            y: iy as f32,
            response: f32::from_bits(!((k >> 32) as u32)),
        };
    }
}

/// The detector's bucket grid (one bucket when bucketing is off); the pipeline uses the same
/// grid to share buckets between tracks and new corners.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Buckets {
    size: usize,
    cols: usize,
    rows: usize,
}

impl Buckets {
    pub(crate) fn new(size: usize, width: usize, height: usize) -> Self {
        match size {
            0 => Self {
                size: 0,
                cols: 1,
                rows: 1,
            },
            s => Self {
                size: s,
                cols: width.div_ceil(s).max(1),
                rows: height.div_ceil(s).max(1),
            },
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.cols * self.rows
    }

    pub(crate) fn of(&self, x: f32, y: f32) -> usize {
        let (bx, by) = self.cell_of(x, y);
        by * self.cols + bx
    }

    /// Column and row of the bucket of (x, y), clamped to the grid.
    pub(crate) fn cell_of(&self, x: f32, y: f32) -> (usize, usize) {
        if self.size == 0 {
            return (0, 0);
        }
        (
            ((x.max(0.0) as usize) / self.size).min(self.cols - 1),
            ((y.max(0.0) as usize) / self.size).min(self.rows - 1),
        )
    }

    /// Into `cols` and `rows`, for a `width` x `height` image: `of(x, y) == rows[y] + cols[x]`
    /// for whole pixels, counted up without a division.
    pub(crate) fn fill_axes(
        &self,
        width: usize,
        height: usize,
        cols: &mut Vec<u32>,
        rows: &mut Vec<u32>,
    ) {
        let axis = |n: usize, last: usize, scale: usize, out: &mut Vec<u32>| {
            out.clear();
            let (mut b, mut next) = (0, self.size);
            for i in 0..n {
                if self.size > 0 && i == next {
                    (b, next) = ((b + 1).min(last), next + self.size);
                }
                out.push((b * scale) as u32);
            }
        };
        axis(width, self.cols - 1, 1, cols);
        axis(height, self.rows - 1, self.cols, rows);
    }

    /// Whether the image is bucketed at all (a bucket size of 0 turns it off).
    pub(crate) fn enabled(&self) -> bool {
        self.size > 0
    }

    pub(crate) fn cols(&self) -> usize {
        self.cols
    }

    pub(crate) fn rows(&self) -> usize {
        self.rows
    }
}

/// Local maxima of `resp` (`w` wide) above `thresh` over the rows `rows`, in raster order,
/// appended to `out`: strict within the (2r+1)² window, ties broken towards the first pixel in
/// raster order. Columns within `border` of the sides are skipped; `pass` is scratch.
#[allow(clippy::too_many_arguments)]
pub(super) fn nms_rows(
    resp: &[f32],
    w: usize,
    rows: std::ops::Range<usize>,
    border: usize,
    thresh: f32,
    r: usize,
    pass: &mut Vec<u8>,
    out: &mut Vec<Corner>,
) {
    let r = r as isize;
    for y in rows {
        let row = &resp[y * w..(y + 1) * w];
        // Cheap 3x3 rejection before the full window (most pixels fail here), as a
        // vectorised mask over the row.
        let (x0, x1) = (border, w - border);
        nms_prefilter(
            &row[x0 - 1..x1 + 1],
            &resp[(y - 1) * w + x0..(y - 1) * w + x1],
            &resp[(y + 1) * w + x0..(y + 1) * w + x1],
            thresh,
            pass,
        );
        // Skip eight rejected pixels at a time.
        let (chunks, _) = pass.as_chunks::<8>();
        let survivors = chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| u64::from_ne_bytes(**c) != 0)
            .flat_map(|(k, _)| 8 * k..8 * k + 8)
            .chain(8 * chunks.len()..pass.len())
            .filter(|&i| pass[i] != 0);
        for i in survivors {
            let x = x0 + i;
            let v = row[x];
            let mut is_max = true;
            'win: for dy in -r..=r {
                let yy = (y as isize + dy) as usize;
                let rr = &resp[yy * w..(yy + 1) * w];
                for dx in -r..=r {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let o = rr[(x as isize + dx) as usize];
                    if o > v || (o == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'win;
                    }
                }
            }
            if is_max {
                out.push(Corner {
                    ix: x as u32,
                    iy: y as u32,
                    x: x as f32,
                    y: y as f32,
                    response: v,
                });
            }
        }
    }
}

crate::base::simd::avx2_dispatch! {
    /// pass[i] = 1 where mid[i + 1] is above `thresh` and not below its four neighbours
    /// (mid[i], mid[i + 2], up[i], down[i]).
    pub(super) fn nms_prefilter(mid: &[f32], up: &[f32], down: &[f32], thresh: f32, pass: &mut Vec<u8>) -> () => nms_prefilter_impl
}

#[inline(always)]
pub(super) fn nms_prefilter_impl(
    mid: &[f32],
    up: &[f32],
    down: &[f32],
    thresh: f32,
    pass: &mut Vec<u8>,
) {
    let n = up.len().min(down.len()).min(mid.len().saturating_sub(2));
    pass.resize(n, 0);
    let (l, c, r) = (&mid[..n], &mid[1..n + 1], &mid[2..n + 2]);
    let (u, d, out) = (&up[..n], &down[..n], &mut pass[..n]);
    for i in 0..n {
        let v = c[i];
        // Non-short-circuit `&`: branch-free, so the loop vectorises.
        out[i] = ((v > thresh) & (v >= l[i]) & (v >= r[i]) & (v >= u[i]) & (v >= d[i])) as u8;
    }
}
