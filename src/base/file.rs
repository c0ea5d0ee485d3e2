//! Reading input files: only regular files (links followed to one), with a size bound, so that
//! a path naming a FIFO, a device (`/dev/zero`) or a runaway file is an error at once instead of
//! a read that blocks forever or fills the memory.

use std::io::Read;
use std::path::Path;

use crate::base::error::{Error, Result};

/// The largest image file read (1 GiB; 4 bytes a pixel when `STEREOVO_MAX_PIXELS` raises the
/// size bound above its default).
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;
/// The largest text file read: calibrations, times, trajectories, ground truth (256 MiB).
pub const MAX_TEXT_BYTES: u64 = 1 << 28;

/// The bytes of the regular file `path`, at most `max` of them.
pub fn read_bounded(path: &Path, max: u64) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::InvalidInput(format!(
            "{} is not a regular file (a folder, a device or a pipe): only files are read",
            path.display()
        )));
    }
    if meta.len() > max {
        return Err(Error::InvalidInput(format!(
            "{} is {} MB, more than the {} MB an input file may have",
            path.display(),
            meta.len() / 1_000_000,
            max / 1_000_000
        )));
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    // The bound again while reading: a file that grows after the check is still cut.
    f.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > max {
        return Err(Error::InvalidInput(format!(
            "{} grew past {} MB while it was read",
            path.display(),
            max / 1_000_000
        )));
    }
    Ok(bytes)
}

/// The text of the regular file `path` (UTF-8, at most [`MAX_TEXT_BYTES`]).
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bounded(path, MAX_TEXT_BYTES)?;
    String::from_utf8(bytes)
        .map_err(|_| Error::InvalidInput(format!("{} is not UTF-8 text", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(unix)]
    #[test]
    fn devices_pipes_and_folders_are_refused_at_once() {
        let d = std::env::temp_dir().join(format!("stereovo-file-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        let zero = d.join("zero.png");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = read_bounded(&zero, MAX_IMAGE_BYTES)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let fifo = d.join("fifo.txt");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo on a NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_text(&fifo).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        assert!(read_text(&d).is_err());
        let big = d.join("big.txt");
        std::fs::write(&big, vec![b'x'; 100]).unwrap();
        let e = read_bounded(&big, 10).unwrap_err().to_string();
        assert!(e.contains("more than"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
