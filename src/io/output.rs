//! Output files written only where the user pointed: never through a symbolic link, never onto
//! an input of the same run, never onto another output, never onto a folder.
//!
//! [`check_outputs`] compares every output with every input by what they are on disk (the
//! resolved path, and on Unix the device and inode, so a hard link counts too); the openers
//! refuse to follow a symbolic link at the last component (`O_NOFOLLOW`), and [`create_new`]
//! refuses an existing file (`O_EXCL`), so a link planted in a shared folder is an error, not
//! a write into its target.

use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::base::error::{Error, Result};

/// One file a run writes, with the flag that named it (`--out`), for the messages.
#[derive(Debug, Clone)]
pub struct Output<'a> {
    /// The command-line flag (or parameter) that named it.
    pub flag: &'a str,
    /// The path given.
    pub path: &'a Path,
}

/// One file a run reads, with what it is (`the calibration`), for the messages.
#[derive(Debug, Clone)]
pub struct Input {
    /// What the file is to the run.
    pub what: String,
    /// Its path.
    pub path: PathBuf,
}

impl Input {
    /// An input file described as `what`.
    pub fn new(what: impl Into<String>, path: impl Into<PathBuf>) -> Self {
        Self {
            what: what.into(),
            path: path.into(),
        }
    }
}

/// The identity of a file on disk: its resolved path, and its device and inode where they
/// exist. `None` for a path that does not exist (and so is no input).
#[derive(Debug, Clone, PartialEq, Eq)]
struct FileKey {
    resolved: PathBuf,
    #[cfg(unix)]
    inode: Option<(u64, u64)>,
}

impl FileKey {
    fn same(&self, other: &FileKey) -> bool {
        #[cfg(unix)]
        if let (Some(a), Some(b)) = (self.inode, other.inode) {
            return a == b;
        }
        self.resolved == other.resolved
    }
}

/// Where `p` resolves to: the file itself when it exists (links followed), else its folder
/// resolved and its name (a new file). `None` when neither exists.
fn key_of(p: &Path) -> Option<FileKey> {
    let resolved = match std::fs::canonicalize(p) {
        Ok(r) => r,
        Err(_) => {
            let name = p.file_name()?;
            let parent = match p.parent() {
                Some(d) if !d.as_os_str().is_empty() => d,
                _ => Path::new("."),
            };
            std::fs::canonicalize(parent).ok()?.join(name)
        }
    };
    #[cfg(unix)]
    let inode = {
        use std::os::unix::fs::MetadataExt;
        std::fs::metadata(&resolved)
            .ok()
            .map(|m| (m.dev(), m.ino()))
    };
    Some(FileKey {
        resolved,
        #[cfg(unix)]
        inode,
    })
}

/// Checks, before anything runs, that no output is an existing folder, an input of the run
/// (`inputs`), or the same file as another output. The error names both files and the fix.
pub fn check_outputs(outputs: &[Output<'_>], inputs: &[Input]) -> Result<()> {
    let mut keys = Vec::with_capacity(outputs.len());
    for o in outputs {
        if o.path.as_os_str().is_empty() {
            return Err(Error::InvalidInput(format!(
                "{} is empty: give a file",
                o.flag
            )));
        }
        if o.path.is_dir() {
            return Err(Error::InvalidInput(format!(
                "{} {} is a folder: give a file in it (e.g. {})",
                o.flag,
                o.path.display(),
                o.path.join("trajectory.txt").display()
            )));
        }
        keys.push(key_of(o.path));
    }
    for (i, (a, ka)) in outputs.iter().zip(&keys).enumerate() {
        for (b, kb) in outputs.iter().zip(&keys).skip(i + 1) {
            if let (Some(x), Some(y)) = (ka, kb) {
                if x.same(y) {
                    return Err(Error::InvalidInput(format!(
                        "{} and {} name the same file ({}): give each its own",
                        a.flag,
                        b.flag,
                        a.path.display()
                    )));
                }
            }
        }
    }
    for inp in inputs {
        let Some(ki) = key_of(&inp.path) else {
            continue;
        };
        for (o, ko) in outputs.iter().zip(&keys) {
            if let Some(ko) = ko {
                if ko.same(&ki) {
                    return Err(Error::InvalidInput(format!(
                        "{} {} is {} of this run ({}): it would be overwritten; write the \
                         output elsewhere",
                        o.flag,
                        o.path.display(),
                        inp.what,
                        inp.path.display()
                    )));
                }
            }
        }
    }
    Ok(())
}

fn options() -> OpenOptions {
    let mut o = OpenOptions::new();
    o.write(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // O_NONBLOCK: opening a FIFO with no reader fails (ENXIO) instead of blocking;
        // it changes nothing for regular files.
        o.custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK);
    }
    o
}

/// The error of an open refused because the path is a symbolic link, said so.
fn open_error(path: &Path, e: std::io::Error) -> Error {
    let link = std::fs::symlink_metadata(path)
        .map(|m| m.file_type().is_symlink())
        .unwrap_or(false);
    if link {
        Error::InvalidInput(format!(
            "{} is a symbolic link: outputs are never written through one (remove it, or \
             give the file it points to)",
            path.display()
        ))
    } else {
        Error::io(path, e)
    }
}

/// Creates `path`, which must not exist (`O_EXCL`; a symbolic link there counts as existing).
pub fn create_new(path: &Path) -> Result<BufWriter<File>> {
    let f = options()
        .create_new(true)
        .open(path)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => Error::InvalidInput(format!(
                "{} already exists (and is not replaced)",
                path.display()
            )),
            _ => open_error(path, e),
        })?;
    Ok(BufWriter::new(f))
}

/// Opens `path` for writing without following a symbolic link: appended to (`append`, the
/// file must exist and be a regular file) or created / truncated.
pub fn open_output(path: &Path, append: bool) -> Result<BufWriter<File>> {
    // A folder, a device or a pipe already there is refused before it is opened (a device
    // would be truncated, a pipe would wait for a reader).
    if let Ok(m) = std::fs::symlink_metadata(path) {
        if !m.is_file() && !m.file_type().is_symlink() {
            return Err(not_regular(path));
        }
    }
    let mut o = options();
    if append {
        o.append(true);
    } else {
        o.create(true).truncate(true);
    }
    let f = o.open(path).map_err(|e| open_error(path, e))?;
    let regular = f.metadata().map(|m| m.is_file()).unwrap_or(false);
    if !regular {
        return Err(not_regular(path));
    }
    Ok(BufWriter::new(f))
}

fn not_regular(path: &Path) -> Error {
    Error::InvalidInput(format!(
        "{} is not a regular file: outputs are written to files",
        path.display()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("stereovo-out-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn an_output_that_is_an_input_or_another_output_is_refused() {
        let d = dir("same");
        let calib = d.join("calib.txt");
        std::fs::write(&calib, "x").unwrap();
        let inputs = [Input::new("the calibration", &calib)];
        let out = d.join("est.txt");
        let ok = [Output {
            flag: "--out",
            path: &out,
        }];
        check_outputs(&ok, &inputs).unwrap();
        let bad = [Output {
            flag: "--log",
            path: &calib,
        }];
        let e = check_outputs(&bad, &inputs).unwrap_err().to_string();
        assert!(e.contains("--log") && e.contains("the calibration"), "{e}");
        // Another spelling of the same path, and two outputs on one file.
        let dotted = d.join(".").join("calib.txt");
        let e = check_outputs(
            &[Output {
                flag: "--out",
                path: &dotted,
            }],
            &inputs,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("the calibration"), "{e}");
        let e = check_outputs(
            &[
                Output {
                    flag: "--out",
                    path: &out,
                },
                Output {
                    flag: "--log",
                    path: &out,
                },
            ],
            &[],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("the same file"), "{e}");
        let e = check_outputs(
            &[Output {
                flag: "--out",
                path: &d,
            }],
            &[],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("is a folder"), "{e}");
        #[cfg(unix)]
        {
            let hard = d.join("hard.txt");
            std::fs::hard_link(&calib, &hard).unwrap();
            let e = check_outputs(
                &[Output {
                    flag: "--out",
                    path: &hard,
                }],
                &inputs,
            )
            .unwrap_err()
            .to_string();
            assert!(e.contains("the calibration"), "{e}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn no_write_goes_through_a_symbolic_link() {
        let d = dir("link");
        let victim = d.join("important.txt");
        std::fs::write(&victim, "keep").unwrap();
        let link = d.join("est.txt.partial");
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        let e = create_new(&link).unwrap_err().to_string();
        assert!(e.contains("already exists"), "{e}");
        for append in [false, true] {
            let e = open_output(&link, append).unwrap_err().to_string();
            assert!(e.contains("symbolic link"), "{e}");
        }
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    }

    #[cfg(unix)]
    #[test]
    fn a_pipe_or_a_folder_is_refused_without_waiting() {
        let d = dir("fifo");
        let fifo = d.join("out.txt");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        for append in [false, true] {
            let e = open_output(&fifo, append).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
        }
        let e = open_output(&d, false).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
    }
}
