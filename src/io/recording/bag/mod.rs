//! ROS bags as recordings: a ROS 1 `.bag`, a ROS 2 bag folder (sqlite3 or MCAP storage) or a
//! bare `.mcap` file. Opening walks the bag once: it lists the topics, takes the header stamp
//! of every image message and the first `CameraInfo` of each camera. The left and right
//! topics are the ones given, or the bag's one pair of image topics whose names differ only
//! in `left`/`right`, `cam0`/`cam1` and the like (raw images preferred to their
//! `/compressed` copies). Left and right messages pair by header stamp within half the median
//! left period (or a given tolerance). Without a calibration file the rig comes from the
//! `CameraInfo` beside each image topic (`…/camera_info`): K, D and R of raw cameras with the
//! baseline from the right P; for rectified topics (`…image_rect…`) the P matrices alone.
//! Reading the pairs walks the bag again on a second thread, decoding only the paired images.

mod container;
pub(crate) mod msg;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::mpsc;

use nalgebra::{Matrix3, SMatrix};

use self::container::{bag_err, Container, Flow, Topic};
use self::msg::Encoding;
use super::{pair_by_time, ImageRef, Opened, RecordedPair, RecordingOptions};
use crate::base::error::Result;
use crate::base::image::GrayImage;
use crate::geometry::camera::{Camera, StereoRig};

const IMAGE: &str = "sensor_msgs/Image";
const COMPRESSED: &str = "sensor_msgs/CompressedImage";
const CAMERA_INFO: &str = "sensor_msgs/CameraInfo";

/// The opened bag: where it is and which topics carry the two cameras.
#[derive(Debug, Clone)]
pub(crate) struct Bag {
    path: PathBuf,
    container: Container,
    topics: [String; 2],
}

/// What the first walk found on one topic.
#[derive(Default)]
struct Seen {
    msgtype: String,
    encoding: Option<Encoding>,
    count: usize,
    /// (header stamp ns, message number in the walk) of image messages.
    stamps: Vec<(i64, u64)>,
    /// Why the first image message without a readable header could not be read.
    bad_header: Option<String>,
    first: Option<Vec<u8>>,
}

/// Opens `path` as a bag, or `Ok(None)` when it is not one.
pub(super) fn open(path: &Path, opts: &RecordingOptions) -> Result<Option<Opened>> {
    let Some((container, kind)) = Container::detect(path)? else {
        return Ok(None);
    };
    let mut seen: BTreeMap<String, Seen> = BTreeMap::new();
    let mut n: u64 = 0;
    container.walk(&mut |t: &Topic, data: &[u8]| {
        let s = seen.entry(t.name.clone()).or_default();
        s.msgtype.clone_from(&t.msgtype);
        s.encoding = Some(t.encoding);
        s.count += 1;
        if t.msgtype == IMAGE || t.msgtype == COMPRESSED {
            match msg::header_stamp(data, t.encoding) {
                Ok(st) => s.stamps.push((st, n)),
                Err(e) => {
                    s.bad_header.get_or_insert(e);
                }
            }
        } else if t.msgtype == CAMERA_INFO && s.first.is_none() {
            s.first = Some(data.to_vec());
        }
        n += 1;
        Ok(Flow::Continue)
    })?;
    let [left, right] = choose_topics(path, &seen, opts)?;
    let (l, r) = (&seen[&left], &seen[&right]);
    for (topic, s) in [(&left, l), (&right, r)] {
        if let Some(e) = &s.bad_header {
            return Err(bag_err(
                path,
                format!("an image message has no readable header: {topic}: {e}"),
            ));
        }
    }
    let tol = opts.max_stamp_diff.map(|s| (s * 1e9).round() as i64);
    let sorted = |v: &[(i64, u64)]| {
        let mut v = v.to_vec();
        v.sort_unstable();
        v
    };
    let (pairs, unpaired) = pair_by_time(
        &sorted(&l.stamps),
        &sorted(&r.stamps),
        tol,
        (left.as_str(), right.as_str()),
    );
    if pairs.is_empty() {
        return Err(bag_err(
            path,
            format!(
                "no `{left}` message has a `{right}` message within the stamp tolerance ({} and \
                 {} messages); is --max-stamp-diff too small?",
                l.stamps.len(),
                r.stamps.len()
            ),
        ));
    }
    let pairs: Vec<RecordedPair> = pairs
        .into_iter()
        .map(|(t, a, b)| RecordedPair {
            left: ImageRef::Message {
                topic: left.clone(),
                index: a,
            },
            right: ImageRef::Message {
                topic: right.clone(),
                index: b,
            },
            time: t as f64 * 1e-9,
        })
        .collect();
    let bag = Bag {
        path: path.to_path_buf(),
        container,
        topics: [left.clone(), right.clone()],
    };
    let rig = if opts.calib.is_some() {
        None
    } else {
        Some(rig_from_camera_info(path, &seen, &left, &right)?)
    };
    Ok(Some(Opened {
        kind,
        rig,
        pairs,
        unpaired,
        bag: Some(std::sync::Arc::new(bag)),
    }))
}

/// The substitutions that turn a left topic name into its right one.
const SIDES: [(&str, &str); 8] = [
    ("left", "right"),
    ("Left", "Right"),
    ("cam0", "cam1"),
    ("camera0", "camera1"),
    ("cam_0", "cam_1"),
    ("camera_0", "camera_1"),
    ("infra1", "infra2"),
    ("image_0", "image_1"),
];

fn choose_topics(
    path: &Path,
    seen: &BTreeMap<String, Seen>,
    opts: &RecordingOptions,
) -> Result<[String; 2]> {
    let images: Vec<&String> = seen
        .iter()
        .filter(|(_, s)| s.msgtype == IMAGE || s.msgtype == COMPRESSED)
        .map(|(k, _)| k)
        .collect();
    let listing = || {
        if images.is_empty() {
            let all: Vec<String> = seen
                .iter()
                .map(|(k, s)| format!("{k} ({})", s.msgtype))
                .collect();
            format!("it has no image topics (its topics: {})", all.join(", "))
        } else {
            let l: Vec<String> = images
                .iter()
                .map(|k| format!("{k} ({}, {} messages)", seen[*k].msgtype, seen[*k].count))
                .collect();
            format!("its image topics are: {}", l.join(", "))
        }
    };
    let check = |t: &str, flag: &str| -> Result<String> {
        if images.iter().any(|k| k.as_str() == t) {
            Ok(t.to_string())
        } else {
            Err(bag_err(
                path,
                format!("{flag} `{t}`: no such image topic; {}", listing()),
            ))
        }
    };
    let partner = |t: &str, to_right: bool| -> Option<String> {
        SIDES.iter().find_map(|(l, r)| {
            let (a, b) = if to_right { (l, r) } else { (r, l) };
            let other = t.replace(a, b);
            (other != t && images.iter().any(|k| **k == other)).then_some(other)
        })
    };
    match (&opts.left_topic, &opts.right_topic) {
        (Some(l), Some(r)) => Ok([check(l, "--left-topic")?, check(r, "--right-topic")?]),
        (Some(l), None) => {
            let l = check(l, "--left-topic")?;
            let r = partner(&l, true).ok_or_else(|| {
                bag_err(
                    path,
                    format!(
                        "no right topic matches `{l}`; give --right-topic ({})",
                        listing()
                    ),
                )
            })?;
            Ok([l, r])
        }
        (None, Some(r)) => {
            let r = check(r, "--right-topic")?;
            let l = partner(&r, false).ok_or_else(|| {
                bag_err(
                    path,
                    format!(
                        "no left topic matches `{r}`; give --left-topic ({})",
                        listing()
                    ),
                )
            })?;
            Ok([l, r])
        }
        (None, None) => {
            let mut pairs: Vec<[String; 2]> = images
                .iter()
                .filter_map(|l| partner(l, true).map(|r| [l.to_string(), r]))
                .collect();
            pairs.dedup();
            if pairs.len() > 1 {
                // A raw pair and its compressed copy: take the raw one.
                let raw: Vec<[String; 2]> = pairs
                    .iter()
                    .filter(|p| !p[0].ends_with("/compressed"))
                    .cloned()
                    .collect();
                if raw.len() == 1 {
                    pairs = raw;
                }
            }
            match pairs.as_slice() {
                [one] => Ok(one.clone()),
                [] => Err(bag_err(
                    path,
                    format!(
                        "no pair of left/right image topics found; give --left-topic and \
                         --right-topic ({})",
                        listing()
                    ),
                )),
                many => {
                    let l: Vec<String> = many
                        .iter()
                        .map(|p| format!("{} + {}", p[0], p[1]))
                        .collect();
                    Err(bag_err(
                        path,
                        format!(
                            "{} pairs of image topics ({}); choose one with --left-topic and \
                             --right-topic",
                            many.len(),
                            l.join(", ")
                        ),
                    ))
                }
            }
        }
    }
}

/// `…/camera_info` beside an image topic (`/a/left/image_raw[/compressed]` → `/a/left/camera_info`).
fn info_topic(image: &str) -> String {
    let base = image.strip_suffix("/compressed").unwrap_or(image);
    match base.rsplit_once('/') {
        Some((parent, _)) => format!("{parent}/camera_info"),
        None => "camera_info".into(),
    }
}

fn rig_from_camera_info(
    path: &Path,
    seen: &BTreeMap<String, Seen>,
    left: &str,
    right: &str,
) -> Result<StereoRig> {
    let infos: Vec<&String> = seen
        .iter()
        .filter(|(_, s)| s.msgtype == CAMERA_INFO)
        .map(|(k, _)| k)
        .collect();
    let get = |image: &str| -> Result<(String, msg::CameraInfo)> {
        let t = info_topic(image);
        let s = seen.get(&t).filter(|s| s.msgtype == CAMERA_INFO);
        let (Some(data), Some(enc)) =
            (s.and_then(|s| s.first.as_ref()), s.and_then(|s| s.encoding))
        else {
            let have = if infos.is_empty() {
                "it has no CameraInfo topics".to_string()
            } else {
                format!(
                    "its CameraInfo topics: {}",
                    infos
                        .iter()
                        .map(|s| s.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            };
            return Err(bag_err(
                path,
                format!("no CameraInfo for `{image}` (looked for `{t}`; {have}); give the calibration with --calib FILE"),
            ));
        };
        let ci = msg::camera_info(data, enc).map_err(|e| bag_err(path, format!("{t}: {e}")))?;
        Ok((t, ci))
    };
    let (lt, li) = get(left)?;
    let (rt, ri) = get(right)?;
    let rectified = left.contains("rect") && right.contains("rect");
    rig_from_infos((&lt, &li), (&rt, &ri), rectified).map_err(|e| bag_err(path, e))
}

/// The rig of a left and a right `CameraInfo` (each with the topic it came on, for errors):
/// for rectified images the P matrices alone (K, D and R are the raw camera's), else K, D
/// and R of the raw cameras with the baseline from the right P.
pub(crate) fn rig_from_infos(
    (lt, li): (&str, &msg::CameraInfo),
    (rt, ri): (&str, &msg::CameraInfo),
    rectified: bool,
) -> std::result::Result<StereoRig, String> {
    let err = |t: &str, e: String| format!("{t}: {e}");
    let p = |ci: &msg::CameraInfo| SMatrix::<f64, 3, 4>::from_row_slice(&ci.p);
    if rectified {
        let (pl, pr) = (p(li), p(ri));
        let b = -pr[(0, 3)] / pr[(0, 0)];
        let k = pl.fixed_view::<3, 3>(0, 0).into_owned();
        return StereoRig::rectified(&k, b, li.width, li.height)
            .map_err(|e| err(rt, format!("{e} (from P[0,3] = -fx * baseline)")));
    }
    let cam = |t: &str,
               ci: &msg::CameraInfo|
     -> std::result::Result<(Camera, Matrix3<f64>), String> {
        let k = Matrix3::from_row_slice(&ci.k);
        let c = Camera::from_k(&k, ci.width, ci.height).map_err(|e| err(t, format!("K: {e}")))?;
        let model = if ci.distortion_model.is_empty() {
            "plumb_bob"
        } else {
            &ci.distortion_model
        };
        let d = crate::io::calib::distortion_from_coeffs(&ci.d, model)
            .map_err(|e| err(t, format!("D: {e}")))?;
        let c = c
            .with_distortion(d)
            .map_err(|e| err(t, format!("D: {e}")))?;
        Ok((c, Matrix3::from_row_slice(&ci.r)))
    };
    let (lc, lr) = cam(lt, li)?;
    let (rc, rr) = cam(rt, ri)?;
    crate::io::calib::ros_stereo_rig(lc, &lr, rc, &rr, &p(ri)).map_err(|e| err(rt, e))
}

/// One decoded pair, or why it could not be read.
pub(crate) type PairResult = Result<(GrayImage, GrayImage)>;

impl Bag {
    /// Decodes the pairs from `start` on, in order, on a second thread that walks the bag;
    /// the receiver gets one result per pair (at most a few waiting: the channel is bounded).
    pub(crate) fn stream(
        &self,
        pairs: &[RecordedPair],
        start: usize,
    ) -> mpsc::Receiver<PairResult> {
        let (tx, rx) = mpsc::sync_channel::<PairResult>(2);
        let mut wanted: HashMap<u64, (usize, usize)> = HashMap::new();
        for (i, p) in pairs.iter().enumerate().skip(start) {
            for (side, r) in [&p.left, &p.right].into_iter().enumerate() {
                if let ImageRef::Message { index, .. } = r {
                    wanted.insert(*index, (i, side));
                }
            }
        }
        let total = pairs.len();
        let bag = self.clone();
        std::thread::spawn(move || {
            let mut slots: BTreeMap<usize, [Option<Result<GrayImage>>; 2]> = BTreeMap::new();
            let mut next = start;
            let mut n: u64 = 0;
            let walked = bag.container.walk(&mut |t: &Topic, data: &[u8]| {
                let k = n;
                n += 1;
                let Some(&(i, side)) = wanted.get(&k) else {
                    return Ok(Flow::Continue);
                };
                let img = match t.msgtype.as_str() {
                    IMAGE => msg::image(data, t.encoding),
                    _ => msg::compressed_image(data, t.encoding),
                }
                .map_err(|e| bag_err(&bag.path, format!("{} message {k}: {e}", bag.topics[side])));
                slots.entry(i).or_default()[side] = Some(img);
                // Hand over every pair that is complete, in order.
                while let Some(entry) = slots.first_entry() {
                    if *entry.key() != next || entry.get().iter().any(Option::is_none) {
                        break;
                    }
                    let [Some(l), Some(r)] = entry.remove() else {
                        break;
                    };
                    if tx.send(l.and_then(|l| r.map(|r| (l, r)))).is_err() {
                        return Ok(Flow::Stop);
                    }
                    next += 1;
                }
                Ok(if next >= total {
                    Flow::Stop
                } else {
                    Flow::Continue
                })
            });
            // A walk that broke off (or a pair that never completed) still answers every pair.
            let why = match walked {
                Err(e) => e.to_string(),
                Ok(()) => "its messages were not found on the second reading".into(),
            };
            for _ in next..total {
                if tx.send(Err(bag_err(&bag.path, why.clone()))).is_err() {
                    break;
                }
            }
        });
        rx
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(topics: &[(&str, &str)]) -> BTreeMap<String, Seen> {
        topics
            .iter()
            .map(|(t, ty)| {
                let s = Seen {
                    msgtype: ty.to_string(),
                    count: 3,
                    ..Default::default()
                };
                (t.to_string(), s)
            })
            .collect()
    }

    fn pick(topics: &[(&str, &str)]) -> std::result::Result<[String; 2], String> {
        choose_topics(
            Path::new("x.bag"),
            &seen(topics),
            &RecordingOptions::default(),
        )
        .map_err(|e| e.to_string())
    }

    #[test]
    fn finds_the_one_left_right_pair_and_prefers_raw_to_compressed() {
        let got = pick(&[
            ("/cam0/image_raw", IMAGE),
            ("/cam1/image_raw", IMAGE),
            ("/cam0/camera_info", CAMERA_INFO),
            ("/imu", "sensor_msgs/Imu"),
        ]);
        assert_eq!(got.unwrap(), ["/cam0/image_raw", "/cam1/image_raw"]);
        let got = pick(&[
            ("/s/left/image_raw", IMAGE),
            ("/s/right/image_raw", IMAGE),
            ("/s/left/image_raw/compressed", COMPRESSED),
            ("/s/right/image_raw/compressed", COMPRESSED),
        ]);
        assert_eq!(got.unwrap(), ["/s/left/image_raw", "/s/right/image_raw"]);
        let got = pick(&[
            ("/camera/infra1/image_rect_raw", IMAGE),
            ("/camera/infra2/image_rect_raw", IMAGE),
            ("/camera/color/image_raw", IMAGE),
        ]);
        assert_eq!(
            got.unwrap(),
            [
                "/camera/infra1/image_rect_raw",
                "/camera/infra2/image_rect_raw"
            ]
        );
    }

    #[test]
    fn two_pairs_or_none_ask_for_the_topics() {
        let e = pick(&[
            ("/a/left/image_raw", IMAGE),
            ("/a/right/image_raw", IMAGE),
            ("/b/left/image_raw", IMAGE),
            ("/b/right/image_raw", IMAGE),
        ])
        .unwrap_err();
        assert!(
            e.contains("2 pairs")
                && e.contains("/b/left/image_raw + /b/right/image_raw")
                && e.contains("--left-topic"),
            "{e}"
        );
        let e = pick(&[("/front/image", IMAGE), ("/imu", "sensor_msgs/Imu")]).unwrap_err();
        assert!(
            e.contains("no pair") && e.contains("/front/image (sensor_msgs/Image, 3 messages)"),
            "{e}"
        );
        let e = pick(&[("/imu", "sensor_msgs/Imu")]).unwrap_err();
        assert!(
            e.contains("no image topics") && e.contains("/imu (sensor_msgs/Imu)"),
            "{e}"
        );
    }

    #[test]
    fn camera_info_sits_beside_the_image_topic() {
        assert_eq!(info_topic("/s/left/image_raw"), "/s/left/camera_info");
        assert_eq!(
            info_topic("/s/left/image_raw/compressed"),
            "/s/left/camera_info"
        );
        assert_eq!(info_topic("image"), "camera_info");
    }
}

#[cfg(test)]
mod camera_info_tests {
    use super::*;

    /// A ROS 1 `CameraInfo`: header, height, width, distortion_model, D, K, R, P, binning, roi.
    fn ros1_info(w: u32, h: u32, d: &[f64], k: &[f64; 9], r: &[f64; 9], p: &[f64; 12]) -> Vec<u8> {
        let mut b = Vec::new();
        for v in [1u32, 2, 3, 0] {
            b.extend(v.to_le_bytes()); // seq, secs, nsecs, empty frame_id
        }
        b.extend(h.to_le_bytes());
        b.extend(w.to_le_bytes());
        b.extend(9u32.to_le_bytes());
        b.extend(b"plumb_bob");
        b.extend((d.len() as u32).to_le_bytes());
        for v in d.iter().chain(k).chain(r).chain(p) {
            b.extend(v.to_le_bytes());
        }
        for _ in 0..6 {
            b.extend(0u32.to_le_bytes()); // binning x/y, roi x, y, h, w
        }
        b.push(0); // roi.do_rectify
        b
    }

    fn seen_with(infos: &[(&str, Vec<u8>)]) -> BTreeMap<String, Seen> {
        infos
            .iter()
            .map(|(t, data)| {
                let s = Seen {
                    msgtype: CAMERA_INFO.into(),
                    encoding: Some(Encoding::Ros1),
                    count: 1,
                    first: Some(data.clone()),
                    ..Default::default()
                };
                (t.to_string(), s)
            })
            .collect()
    }

    const K: [f64; 9] = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0];
    const I: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

    fn p(tx: f64) -> [f64; 12] {
        [
            500.0, 0.0, 320.0, tx, 0.0, 500.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        ]
    }

    /// CameraInfo of `/s/left` and `/s/right`: K, distortion `d`, R = I, the right camera
    /// `baseline` to the right.
    fn pair_with_baseline(d: &[f64], baseline: f64) -> BTreeMap<String, Seen> {
        seen_with(&[
            (
                "/s/left/camera_info",
                ros1_info(640, 480, d, &K, &I, &p(0.0)),
            ),
            (
                "/s/right/camera_info",
                ros1_info(640, 480, d, &K, &I, &p(-500.0 * baseline)),
            ),
        ])
    }

    #[test]
    fn raw_topics_take_k_d_r_and_the_baseline_from_p() {
        let d = [-0.1, 0.01, 0.0, 0.0, 0.0];
        let seen = pair_with_baseline(&d, 0.12);
        let rig = rig_from_camera_info(
            Path::new("x.bag"),
            &seen,
            "/s/left/image_raw",
            "/s/right/image_raw",
        )
        .unwrap();
        assert!((rig.baseline() - 0.12).abs() < 1e-12);
        assert!((rig.t_right_left.translation.vector.x + 0.12).abs() < 1e-12);
        assert!(!rig.left.distortion.is_none() && rig.left.cx == 319.5);
    }

    #[test]
    fn rectified_topics_take_the_p_matrices_alone() {
        let d = [-0.3, 0.1, 0.0, 0.0, 0.0];
        let seen = pair_with_baseline(&d, 0.12);
        let rig = rig_from_camera_info(
            Path::new("x.bag"),
            &seen,
            "/s/left/image_rect",
            "/s/right/image_rect",
        )
        .unwrap();
        assert!(rig.is_rectified() && rig.left.distortion.is_none());
        assert_eq!((rig.left.cx, rig.left.cy), (320.0, 240.0));
        assert!((rig.baseline() - 0.12).abs() < 1e-12);
    }

    #[test]
    fn swapped_or_missing_camera_info_is_an_error_that_says_so() {
        let seen = seen_with(&[
            (
                "/s/left/camera_info",
                ros1_info(640, 480, &[0.0; 5], &K, &I, &p(-60.0)),
            ),
            (
                "/s/right/camera_info",
                ros1_info(640, 480, &[0.0; 5], &K, &I, &p(0.0)),
            ),
        ]);
        let e = rig_from_camera_info(
            Path::new("x.bag"),
            &seen,
            "/s/left/image_raw",
            "/s/right/image_raw",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("/s/right/camera_info") && e.contains("swapped"),
            "{e}"
        );
        let e = rig_from_camera_info(Path::new("x.bag"), &seen, "/a/image", "/b/image")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("looked for `/a/camera_info`")
                && e.contains("/s/left/camera_info")
                && e.contains("--calib"),
            "{e}"
        );
    }
}
