//! The three message layouts a stereo bag needs, decoded directly from their bytes:
//! `sensor_msgs/Image`, `sensor_msgs/CompressedImage` and `sensor_msgs/CameraInfo`, in ROS 1
//! serialisation (little-endian, packed, `uint32` lengths) or ROS 2's CDR (a 4-byte
//! encapsulation header, then each primitive aligned to its size from the end of that header;
//! strings carry their NUL). Image encodings follow `sensor_msgs/image_encodings.h`; colour
//! becomes grey with the same weights as an image file (`image`'s Rec. 709 luma), 16-bit
//! becomes 8-bit as a 16-bit PNG does, and a Bayer mosaic becomes grey by the 3x3 kernel
//! [1 2 1; 2 4 2; 1 2 1]/16, which weighs R, G and B as (R + 2G + B)/4 at every pixel whatever
//! the pattern, without shifting the image.

use crate::base::image::GrayImage;

/// How a message's bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Encoding {
    /// ROS 1 serialisation.
    Ros1,
    /// ROS 2 CDR (XCDR1, either byte order).
    Cdr,
}

type R<T> = std::result::Result<T, String>;

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Where CDR alignment counts from (after the encapsulation header).
    origin: usize,
    cdr: bool,
    big_endian: bool,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], enc: Encoding) -> R<Self> {
        match enc {
            Encoding::Ros1 => Ok(Self {
                buf,
                pos: 0,
                origin: 0,
                cdr: false,
                big_endian: false,
            }),
            Encoding::Cdr => {
                let head = buf
                    .get(..4)
                    .ok_or("the message is shorter than its CDR header")?;
                let big_endian = match (head[0], head[1]) {
                    (0, 0) => true,
                    (0, 1) => false,
                    (a, b) => {
                        return Err(format!(
                            "CDR encapsulation {a:#04x}{b:02x} is not supported (plain CDR only)"
                        ))
                    }
                };
                Ok(Self {
                    buf,
                    pos: 4,
                    origin: 4,
                    cdr: true,
                    big_endian,
                })
            }
        }
    }

    fn align(&mut self, n: usize) {
        if self.cdr {
            let off = (self.pos - self.origin) % n;
            if off != 0 {
                self.pos += n - off;
            }
        }
    }

    fn take(&mut self, n: usize, what: &str) -> R<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(e) => {
                let s = &self.buf[self.pos..e];
                self.pos = e;
                Ok(s)
            }
            None => Err(format!(
                "the message ends early (in `{what}`: {n} bytes wanted at {}, {} in all)",
                self.pos,
                self.buf.len()
            )),
        }
    }

    fn u8(&mut self, what: &str) -> R<u8> {
        Ok(self.take(1, what)?[0])
    }

    fn u32(&mut self, what: &str) -> R<u32> {
        self.align(4);
        let b: [u8; 4] = self
            .take(4, what)?
            .try_into()
            .map_err(|_| format!("`{what}`"))?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    fn f64(&mut self, what: &str) -> R<f64> {
        self.align(8);
        let b: [u8; 8] = self
            .take(8, what)?
            .try_into()
            .map_err(|_| format!("`{what}`"))?;
        Ok(if self.big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        })
    }

    fn string(&mut self, what: &str) -> R<String> {
        let n = self.u32(what)? as usize;
        let mut s = self.take(n, what)?;
        if self.cdr {
            if let [head @ .., 0] = s {
                s = head;
            }
        }
        Ok(String::from_utf8_lossy(s).into_owned())
    }

    fn bytes(&mut self, what: &str) -> R<&'a [u8]> {
        let n = self.u32(what)? as usize;
        self.take(n, what)
    }

    fn f64s<const N: usize>(&mut self, what: &str) -> R<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }

    /// `std_msgs/Header`; returns the stamp in ns.
    fn header(&mut self) -> R<i64> {
        if !self.cdr {
            self.u32("header.seq")?;
        }
        let sec = self.u32("header.stamp.sec")?;
        let nsec = self.u32("header.stamp.nanosec")?;
        self.string("header.frame_id")?;
        // ROS 1 stamps are unsigned, ROS 2's seconds signed.
        let sec = if self.cdr {
            sec as i32 as i64
        } else {
            sec as i64
        };
        Ok(sec * 1_000_000_000 + nsec as i64)
    }
}

/// The header stamp (ns) of any message that starts with a `std_msgs/Header`.
pub(crate) fn header_stamp(data: &[u8], enc: Encoding) -> R<i64> {
    Reader::new(data, enc)?.header()
}

/// `sensor_msgs/CameraInfo`, as far as a calibration needs it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CameraInfo {
    pub width: usize,
    pub height: usize,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
}

pub(crate) fn camera_info(data: &[u8], enc: Encoding) -> R<CameraInfo> {
    let mut r = Reader::new(data, enc)?;
    r.header()?;
    let height = r.u32("height")? as usize;
    let width = r.u32("width")? as usize;
    let distortion_model = r.string("distortion_model")?;
    let n = r.u32("D")? as usize;
    if n > 64 {
        return Err(format!("{n} distortion coefficients: not a CameraInfo"));
    }
    let d = (0..n).map(|_| r.f64("D")).collect::<R<Vec<f64>>>()?;
    Ok(CameraInfo {
        width,
        height,
        distortion_model,
        d,
        k: r.f64s("K")?,
        r: r.f64s("R")?,
        p: r.f64s("P")?,
    })
}

/// The encodings `image` accepts, for error messages.
pub(crate) const ENCODINGS: &str = "mono8, mono16, 8UC1, 16UC1, rgb8, bgr8, rgba8, bgra8, \
     bayer_rggb8/bggr8/gbrg8/grbg8 (and their 16-bit forms)";

/// `sensor_msgs/Image` as an 8-bit grey image.
pub(crate) fn image(data: &[u8], enc: Encoding) -> R<GrayImage> {
    let mut r = Reader::new(data, enc)?;
    r.header()?;
    let height = r.u32("height")? as usize;
    let width = r.u32("width")? as usize;
    let encoding = r.string("encoding")?;
    let big_endian = r.u8("is_bigendian")? != 0;
    let step = r.u32("step")? as usize;
    let pixels = r.bytes("data")?;
    let e = encoding.to_ascii_lowercase();
    let (channels, depth) = match e.as_str() {
        "mono8" | "8uc1" => (1, 1),
        "mono16" | "16uc1" => (1, 2),
        "rgb8" | "bgr8" | "8uc3" => (3, 1),
        "rgba8" | "bgra8" | "8uc4" => (4, 1),
        _ if e.starts_with("bayer_") && e.ends_with("16") => (1, 2),
        _ if e.starts_with("bayer_") && e.ends_with('8') => (1, 1),
        _ => {
            return Err(format!(
                "image encoding `{encoding}` is not supported (supported: {ENCODINGS})"
            ))
        }
    };
    let row = width * channels * depth;
    if width == 0 || height == 0 || step < row || pixels.len() < step * (height - 1) + row {
        return Err(format!(
            "a {width}x{height} `{encoding}` image needs step >= {row} and {} bytes; it has step \
             {step} and {} bytes",
            step * height.saturating_sub(1) + row,
            pixels.len()
        ));
    }
    // One packed plane of 8-bit samples.
    let mut plane = Vec::with_capacity(width * height * channels);
    for y in 0..height {
        let src = &pixels[y * step..y * step + row];
        if depth == 1 {
            plane.extend_from_slice(src);
        } else {
            plane.extend(src.chunks_exact(2).map(|b| {
                let v = if big_endian {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                };
                // As `image` turns a 16-bit PNG into 8 bits: 257 v -> v.
                ((v as u32 * 255 + 32_767) / 65_535) as u8
            }));
        }
    }
    let bad = |_| "image buffer does not match its size".to_string();
    let gray = match (channels, e.as_str()) {
        (1, _) if e.starts_with("bayer_") => bayer_to_gray(&plane, width, height),
        (1, _) => plane,
        (3, _) | (4, _) => {
            if e.starts_with("bgr") {
                for px in plane.chunks_exact_mut(channels) {
                    px.swap(0, 2);
                }
            }
            let (w, h) = (width as u32, height as u32);
            let img = if channels == 3 {
                image::DynamicImage::ImageRgb8(
                    image::RgbImage::from_raw(w, h, plane).ok_or("rgb buffer")?,
                )
            } else {
                image::DynamicImage::ImageRgba8(
                    image::RgbaImage::from_raw(w, h, plane).ok_or("rgba buffer")?,
                )
            };
            img.into_luma8().into_raw()
        }
        _ => return Err(format!("image encoding `{encoding}`")),
    };
    GrayImage::from_vec(gray, width, height).map_err(|e| bad(e.to_string()))
}

/// `sensor_msgs/CompressedImage` (JPEG or PNG) as an 8-bit grey image.
pub(crate) fn compressed_image(data: &[u8], enc: Encoding) -> R<GrayImage> {
    let mut r = Reader::new(data, enc)?;
    r.header()?;
    let format = r.string("format")?;
    if format.contains("compressedDepth") {
        return Err(format!(
            "CompressedImage format `{format}` (a depth image) is not supported"
        ));
    }
    let bytes = r.bytes("data")?;
    crate::base::image::decode_gray(bytes)
        .map_err(|e| format!("CompressedImage (format `{format}`): {e}"))
}

/// (R + 2G + B)/4 at every pixel of a Bayer mosaic: the 3x3 binomial kernel, mirrored at the
/// border (x = -1 reads x = 1, which keeps the pattern's parity).
fn bayer_to_gray(m: &[u8], w: usize, h: usize) -> Vec<u8> {
    let at = |x: isize, y: isize| -> u32 {
        let mirror = |v: isize, n: usize| -> usize {
            let n = n as isize;
            let v = if v < 0 { -v } else { v };
            (if v >= n { 2 * (n - 1) - v } else { v }).clamp(0, n - 1) as usize
        };
        m[mirror(y, h) * w + mirror(x, w)] as u32
    };
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h as isize {
        for x in 0..w as isize {
            let s = 4 * at(x, y)
                + 2 * (at(x - 1, y) + at(x + 1, y) + at(x, y - 1) + at(x, y + 1))
                + at(x - 1, y - 1)
                + at(x + 1, y - 1)
                + at(x - 1, y + 1)
                + at(x + 1, y + 1);
            out.push(((s + 8) / 16) as u8);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ROS 1 `Image`: header (seq, secs, nsecs, frame_id), height, width, encoding,
    /// is_bigendian, step, data.
    fn ros1_image(w: u32, h: u32, enc: &str, step: u32, data: &[u8]) -> Vec<u8> {
        let mut b = Vec::new();
        for v in [7u32, 12, 345] {
            b.extend(v.to_le_bytes());
        }
        b.extend(4u32.to_le_bytes());
        b.extend(b"cam0");
        b.extend(h.to_le_bytes());
        b.extend(w.to_le_bytes());
        b.extend((enc.len() as u32).to_le_bytes());
        b.extend(enc.as_bytes());
        b.push(0);
        b.extend(step.to_le_bytes());
        b.extend((data.len() as u32).to_le_bytes());
        b.extend(data);
        b
    }

    #[test]
    fn ros1_mono8_with_padded_rows_and_its_stamp() {
        let data = [1u8, 2, 3, 99, 4, 5, 6, 99];
        let msg = ros1_image(3, 2, "mono8", 4, &data);
        let g = image(&msg, Encoding::Ros1).unwrap();
        assert_eq!(g.as_slice(), &[1, 2, 3, 4, 5, 6]);
        assert_eq!(header_stamp(&msg, Encoding::Ros1).unwrap(), 12_000_000_345);
        // Cut short: an error naming the field, not a panic.
        let e = image(&msg[..msg.len() - 3], Encoding::Ros1).unwrap_err();
        assert!(e.contains("data"), "{e}");
    }

    #[test]
    fn mono16_bgr8_and_unknown_encodings() {
        let v: Vec<u8> = [0u16, 257 * 10, 65535]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let g = image(&ros1_image(3, 1, "mono16", 6, &v), Encoding::Ros1).unwrap();
        assert_eq!(g.as_slice(), &[0, 10, 255]);
        // Grey stored as BGR stays that grey.
        let g = image(&ros1_image(1, 1, "bgr8", 3, &[77, 77, 77]), Encoding::Ros1).unwrap();
        assert_eq!(g.as_slice(), &[77]);
        let e = image(&ros1_image(1, 1, "yuv422", 2, &[0, 0]), Encoding::Ros1).unwrap_err();
        assert!(e.contains("yuv422") && e.contains("mono8"), "{e}");
    }

    #[test]
    fn bayer_of_a_flat_colour_is_its_luma_everywhere() {
        // RGGB with R = 200, G = 100, B = 40: (200 + 200 + 40)/4 = 110 at every pixel.
        let (w, h) = (6, 4);
        let m: Vec<u8> = (0..w * h)
            .map(|i| match ((i / w) % 2, (i % w) % 2) {
                (0, 0) => 200,
                (1, 1) => 40,
                _ => 100,
            })
            .collect();
        let g = image(&ros1_image(6, 4, "bayer_rggb8", 6, &m), Encoding::Ros1).unwrap();
        assert!(g.as_slice().iter().all(|&v| v == 110), "{:?}", g.as_slice());
        // The same field in 16 bits, big-endian as some drivers send (256 v: a byte order read
        // wrongly gives v/256): R 200 becomes 199, the grey stays (199 + 200 + 40)/4 -> 110.
        let m16: Vec<u8> = m
            .iter()
            .flat_map(|&v| ((v as u16) << 8).to_be_bytes())
            .collect();
        let mut msg = ros1_image(6, 4, "bayer_gbrg16", 12, &m16);
        // is_bigendian sits just before step (4 bytes) and the data (4 + 48 bytes).
        let at = msg.len() - 48 - 4 - 4 - 1;
        msg[at] = 1;
        let g = image(&msg, Encoding::Ros1).unwrap();
        assert!(g.as_slice().iter().all(|&v| v == 110), "{:?}", g.as_slice());
    }

    #[test]
    fn cdr_camera_info_aligns_doubles_from_the_header_end() {
        // CDR little-endian: encapsulation 00 01 00 00, then Time {i32 sec, u32 nsec}, string
        // "l\0", height, width, "plumb_bob\0", sequence<double> D (5), K, R, P (8-aligned).
        let mut b = vec![0u8, 1, 0, 0];
        let put = |b: &mut Vec<u8>, bytes: &[u8], align: usize| {
            while !(b.len() - 4).is_multiple_of(align) {
                b.push(0);
            }
            b.extend(bytes);
        };
        put(&mut b, &5i32.to_le_bytes(), 4);
        put(&mut b, &6u32.to_le_bytes(), 4);
        put(&mut b, &2u32.to_le_bytes(), 4);
        put(&mut b, b"l\0", 1);
        put(&mut b, &480u32.to_le_bytes(), 4);
        put(&mut b, &640u32.to_le_bytes(), 4);
        put(&mut b, &10u32.to_le_bytes(), 4);
        put(&mut b, b"plumb_bob\0", 1);
        put(&mut b, &5u32.to_le_bytes(), 4);
        for i in 0..(5 + 9 + 9 + 12) {
            put(&mut b, &(i as f64).to_le_bytes(), 8);
        }
        let ci = camera_info(&b, Encoding::Cdr).unwrap();
        assert_eq!((ci.width, ci.height), (640, 480));
        assert_eq!(ci.distortion_model, "plumb_bob");
        assert_eq!(ci.d, [0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(ci.k[0], 5.0);
        assert_eq!(ci.p[11], 34.0);
        assert_eq!(header_stamp(&b, Encoding::Cdr).unwrap(), 5_000_000_006);
        let e = camera_info(&b[..b.len() - 8], Encoding::Cdr).unwrap_err();
        assert!(e.contains("`P`"), "{e}");
    }
}
