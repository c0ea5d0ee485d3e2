//! What the examples share: their flags, and the rendered drives' frames cached as PNGs.
#![allow(dead_code)] // each example uses what it needs

use stereovo::base::image::{load_gray, save_gray};
use stereovo::synth::drives::Drive;
use stereovo::{Error, GrayImage, Result};

/// The argument after `--name`, if given.
pub fn flag(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

/// The argument after `--name`, parsed (`None` when absent or not a `T`).
pub fn parsed<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    flag(args, name).and_then(|v| v.parse().ok())
}

/// Frame `i` of `drive` (`which`: `car` or `rover`): from `cache` when it holds it, else
/// rendered, and written there when a cache is given. `None` past the drive's end.
pub fn drive_frame(
    drive: &Drive,
    which: &str,
    cache: Option<&str>,
    i: usize,
) -> Result<Option<(GrayImage, GrayImage)>> {
    let Some(dir) = cache else {
        return Ok(drive.frame(i));
    };
    let d = std::path::Path::new(dir);
    let (lp, rp) = (
        d.join(format!("{which}_l{i:06}.png")),
        d.join(format!("{which}_r{i:06}.png")),
    );
    if lp.exists() && rp.exists() {
        return Ok(Some((load_gray(&lp)?, load_gray(&rp)?)));
    }
    let Some((l, r)) = drive.frame(i) else {
        return Ok(None);
    };
    std::fs::create_dir_all(d).map_err(|e| Error::InvalidInput(e.to_string()))?;
    save_gray(&l, &lp)?;
    save_gray(&r, &rp)?;
    Ok(Some((l, r)))
}
