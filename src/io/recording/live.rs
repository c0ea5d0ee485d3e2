//! Stereo pairs as they arrive on live ROS 2 topics: single messages decoded from their CDR
//! bytes (what `rclpy` hands over to a subscription made with `raw=True`) by the bag reader's
//! decoders, the rig from a left and a right `CameraInfo` by the bag reader's rule, and a
//! pairer that matches left and right header stamps as they come, with the tolerance rule of
//! [`Recording`](super::Recording)s (half the median left frame period unless given).

use std::collections::VecDeque;

use super::bag::{msg, rig_from_infos};
use super::folders::half_median_gap;
use crate::base::error::{Error, Result};
use crate::base::image::GrayImage;
use crate::geometry::camera::StereoRig;

/// The header stamp (ns) of a ROS 2 message (CDR bytes) that starts with a `std_msgs/Header`.
pub fn header_stamp(cdr: &[u8]) -> Result<i64> {
    msg::header_stamp(cdr, msg::Encoding::Cdr).map_err(Error::InvalidInput)
}

/// A `sensor_msgs/Image` (or, with `compressed`, a `sensor_msgs/CompressedImage`) in CDR
/// bytes: its header stamp (ns) and the image in 8-bit grey, decoded as the bag reader does.
pub fn decode_image(cdr: &[u8], compressed: bool) -> Result<(i64, GrayImage)> {
    let stamp = header_stamp(cdr)?;
    let img = if compressed {
        msg::compressed_image(cdr, msg::Encoding::Cdr)
    } else {
        msg::image(cdr, msg::Encoding::Cdr)
    };
    Ok((stamp, img.map_err(Error::InvalidImage)?))
}

/// The image size (width, height) a `sensor_msgs/CameraInfo` in CDR bytes describes.
pub fn camera_info_size(cdr: &[u8]) -> Result<(usize, usize)> {
    let ci = msg::camera_info(cdr, msg::Encoding::Cdr).map_err(Error::InvalidCalibration)?;
    Ok((ci.width, ci.height))
}

/// The rig of a left and a right `sensor_msgs/CameraInfo` (CDR bytes), as the bag reader makes
/// it: for `rectified` images from the P matrices alone, else from K, D and R of the raw
/// cameras with the baseline from the right P.
pub fn rig_from_camera_info(left: &[u8], right: &[u8], rectified: bool) -> Result<StereoRig> {
    let read = |which: &str, b: &[u8]| {
        msg::camera_info(b, msg::Encoding::Cdr)
            .map_err(|e| Error::InvalidCalibration(format!("{which} CameraInfo: {e}")))
    };
    let (li, ri) = (read("left", left)?, read("right", right)?);
    rig_from_infos(
        ("left/camera_info", &li),
        ("right/camera_info", &ri),
        rectified,
    )
    .map_err(Error::InvalidCalibration)
}

/// Which camera a message came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The left camera.
    Left,
    /// The right camera.
    Right,
}

/// What one message did to a [`StampPairer`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct PairEvent {
    /// A completed pair: (left stamp ns, left id, right id).
    pub pair: Option<(i64, u64, u64)>,
    /// Ids that will never pair (older than a completed pair, or pushed out of the buffer).
    pub dropped: Vec<u64>,
    /// The message's stamp is not after its camera's previous one: it was not used.
    pub out_of_order: bool,
}

/// Pairs left and right messages by header stamp as they arrive, in either order: a message
/// pairs with the waiting message of the other camera nearest in stamp, if within the
/// tolerance (given, or half the median gap of the last left stamps; exact stamps always pair).
/// Messages are known by the caller's ids; at most `capacity` wait per camera.
#[derive(Debug, Clone)]
pub struct StampPairer {
    tol: Option<i64>,
    capacity: usize,
    waiting: [VecDeque<(i64, u64)>; 2],
    last: [Option<i64>; 2],
    left_gaps: VecDeque<i64>,
}

/// How many left gaps the tolerance's median is taken over.
const GAPS: usize = 15;

impl StampPairer {
    /// A pairer with the tolerance `tol_ns` (None: half the median left period), holding at
    /// most `capacity` (at least 1) unpaired messages per camera.
    pub fn new(tol_ns: Option<i64>, capacity: usize) -> Self {
        Self {
            tol: tol_ns,
            capacity: capacity.max(1),
            waiting: [VecDeque::new(), VecDeque::new()],
            last: [None, None],
            left_gaps: VecDeque::new(),
        }
    }

    /// The tolerance now in force (ns).
    pub fn tolerance(&self) -> i64 {
        self.tol
            .unwrap_or_else(|| half_median_gap(self.left_gaps.iter().copied().collect()))
    }

    /// Forgets every waiting message and stamp (after a reset or a new calibration).
    pub fn clear(&mut self) -> Vec<u64> {
        self.last = [None, None];
        self.left_gaps.clear();
        let [a, b] = &mut self.waiting;
        a.drain(..).chain(b.drain(..)).map(|(_, id)| id).collect()
    }

    /// Takes in message `id` of camera `side` stamped `stamp` (ns).
    pub fn push(&mut self, side: Side, stamp: i64, id: u64) -> PairEvent {
        let (me, other) = match side {
            Side::Left => (0, 1),
            Side::Right => (1, 0),
        };
        let mut ev = PairEvent::default();
        if self.last[me].is_some_and(|t| stamp <= t) {
            ev.out_of_order = true;
            ev.dropped.push(id);
            return ev;
        }
        if side == Side::Left {
            if let Some(t) = self.last[0] {
                self.left_gaps.push_back(stamp - t);
                if self.left_gaps.len() > GAPS {
                    self.left_gaps.pop_front();
                }
            }
        }
        self.last[me] = Some(stamp);
        let tol = self.tolerance();
        let best = self.waiting[other]
            .iter()
            .enumerate()
            .filter(|(_, (t, _))| (t - stamp).abs() <= tol)
            .min_by_key(|(_, (t, _))| (t - stamp).abs())
            .map(|(k, _)| k);
        match best {
            Some(k) => {
                let (t_other, id_other) = self.waiting[other][k];
                let (t_left, l, r) = match side {
                    Side::Left => (stamp, id, id_other),
                    Side::Right => (t_other, id_other, id),
                };
                ev.pair = Some((t_left, l, r));
                // What waits from before this pair can no longer pair in order.
                for q in &mut self.waiting {
                    while q
                        .front()
                        .is_some_and(|(t, _)| *t <= t_left.max(stamp).max(t_other))
                    {
                        if let Some((_, d)) = q.pop_front() {
                            if d != id_other {
                                ev.dropped.push(d);
                            }
                        }
                    }
                }
            }
            None => {
                let q = &mut self.waiting[me];
                q.push_back((stamp, id));
                while q.len() > self.capacity {
                    if let Some((_, d)) = q.pop_front() {
                        ev.dropped.push(d);
                    }
                }
            }
        }
        ev
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_stamps_pair_in_either_order() {
        let mut p = StampPairer::new(None, 4);
        assert_eq!(p.push(Side::Left, 100, 1).pair, None);
        assert_eq!(p.push(Side::Right, 100, 2).pair, Some((100, 1, 2)));
        assert_eq!(p.push(Side::Right, 200, 3).pair, None);
        assert_eq!(p.push(Side::Left, 200, 4).pair, Some((200, 4, 3)));
    }

    #[test]
    fn near_stamps_pair_within_half_the_left_period() {
        let mut p = StampPairer::new(None, 4);
        // Until two left stamps give a period, only exact stamps pair.
        assert_eq!(p.push(Side::Left, 0, 1).pair, None);
        assert_eq!(p.push(Side::Right, 3, 2).pair, None);
        assert_eq!(p.push(Side::Left, 100, 3).pair, None);
        assert_eq!(p.tolerance(), 50);
        let ev = p.push(Side::Right, 140, 4);
        assert_eq!(ev.pair, Some((100, 3, 4)));
        // The waiting left 0 and right 3 are older than that pair: they are dropped.
        assert_eq!(ev.dropped, vec![1, 2]);
        assert_eq!(p.push(Side::Right, 260, 5).pair, None);
        assert_eq!(p.push(Side::Left, 200, 6).pair, None, "60 > 50: no pair");
    }

    #[test]
    fn stamps_going_back_are_refused_and_the_buffer_is_bounded() {
        let mut p = StampPairer::new(Some(0), 2);
        p.push(Side::Left, 10, 1);
        let ev = p.push(Side::Left, 10, 2);
        assert!(ev.out_of_order && ev.dropped == vec![2]);
        p.push(Side::Left, 20, 3);
        let ev = p.push(Side::Left, 30, 4);
        assert_eq!(ev.dropped, vec![1], "capacity 2: the oldest leaves");
        assert_eq!(p.push(Side::Right, 20, 5).pair, Some((20, 3, 5)));
        assert_eq!(p.clear(), vec![4]);
    }
}
