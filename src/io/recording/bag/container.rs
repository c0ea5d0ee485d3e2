//! The bag containers, each read by a maintained library and walked message by message in
//! storage order: ROS 1 `.bag` (the `rosbag` crate: chunks, bz2/lz4), ROS 2 bag folders
//! (`metadata.yaml` plus sqlite3 `.db3` files through `rusqlite`, or `.mcap` files) and bare
//! `.mcap` files (the `mcap` crate, zstd/lz4 chunks). A walk opens the files afresh, so a
//! container is only paths and can be walked from any thread.

use std::path::{Path, PathBuf};

use super::msg::Encoding;
use crate::base::error::{Error, Result};

/// A topic as the container declares it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Topic {
    pub name: String,
    /// The message type without ROS 2's `/msg/` (`sensor_msgs/Image`).
    pub msgtype: String,
    pub encoding: Encoding,
}

/// Whether a walk goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Flow {
    Continue,
    Stop,
}

#[derive(Debug, Clone)]
pub(crate) enum Container {
    Ros1(PathBuf),
    Sqlite(Vec<PathBuf>),
    Mcap(Vec<PathBuf>),
}

/// The callback of a walk: each message's topic and bytes; an `Err` ends the walk with it.
pub(crate) type Visit<'a> = dyn FnMut(&Topic, &[u8]) -> std::result::Result<Flow, Error> + 'a;

pub(crate) fn bag_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Bag {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn normalise_type(t: &str) -> String {
    t.replace("/msg/", "/")
}

impl Container {
    /// Recognises `path`: a `.bag` file, a `.mcap` file, or a ROS 2 bag folder.
    pub fn detect(path: &Path) -> Result<Option<(Self, &'static str)>> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if path.is_file() {
            return Ok(match ext.as_deref() {
                Some("bag") => Some((Self::Ros1(path.to_path_buf()), "rosbag1")),
                Some("mcap") => Some((Self::Mcap(vec![path.to_path_buf()]), "mcap")),
                Some("db3") => Some((Self::Sqlite(vec![path.to_path_buf()]), "rosbag2_sqlite3")),
                _ => None,
            });
        }
        let meta = path.join("metadata.yaml");
        if !meta.is_file() {
            return Ok(None);
        }
        ros2_folder(path, &meta).map(Some)
    }

    /// Walks every message in storage order.
    pub fn walk(&self, f: &mut Visit<'_>) -> Result<()> {
        match self {
            Self::Ros1(p) => walk_ros1(p, f),
            Self::Sqlite(files) => {
                for p in files {
                    if walk_sqlite(p, f)? == Flow::Stop {
                        break;
                    }
                }
                Ok(())
            }
            Self::Mcap(files) => {
                for p in files {
                    if walk_mcap(p, f)? == Flow::Stop {
                        break;
                    }
                }
                Ok(())
            }
        }
    }
}

#[derive(serde::Deserialize)]
struct Ros2Metadata {
    rosbag2_bagfile_information: Ros2Info,
}

#[derive(serde::Deserialize)]
struct Ros2Info {
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
    #[serde(default)]
    compression_format: String,
    #[serde(default)]
    compression_mode: String,
}

fn ros2_folder(dir: &Path, meta: &Path) -> Result<(Container, &'static str)> {
    let text = crate::base::file::read_text(meta)?;
    let m: Ros2Metadata = serde_yaml_ng::from_str(&text)
        .map_err(|e| bag_err(meta, format!("not a rosbag2 metadata.yaml: {e}")))?;
    let info = m.rosbag2_bagfile_information;
    if !info.compression_mode.is_empty() && !info.compression_mode.eq_ignore_ascii_case("none") {
        return Err(bag_err(
            meta,
            format!(
                "{} compression ({}) is not supported; write an uncompressed copy with `ros2 bag \
                 convert` (MCAP's own chunk compression is fine)",
                info.compression_mode, info.compression_format
            ),
        ));
    }
    let files: Vec<PathBuf> = info
        .relative_file_paths
        .iter()
        .map(|f| dir.join(f))
        .collect();
    if files.is_empty() {
        return Err(bag_err(meta, "relative_file_paths lists no storage files"));
    }
    if let Some(missing) = files.iter().find(|f| !f.is_file()) {
        return Err(bag_err(
            meta,
            format!("lists {}, which is not there", missing.display()),
        ));
    }
    match info.storage_identifier.as_str() {
        "sqlite3" => Ok((Container::Sqlite(files), "rosbag2_sqlite3")),
        "mcap" => Ok((Container::Mcap(files), "rosbag2_mcap")),
        s => Err(bag_err(
            meta,
            format!("storage `{s}` is not supported (sqlite3 or mcap)"),
        )),
    }
}

/// A ROS 1 bag's `index_pos` (where its connection and chunk index starts), from the bag
/// header record; 0 while a recording is still open or after a crash.
fn ros1_index_pos(path: &Path) -> Result<(u64, u64)> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut head = vec![0u8; 4096];
    let n = f.read(&mut head).map_err(|e| Error::io(path, e))?;
    head.truncate(n);
    let magic = b"#ROSBAG V2.0\n";
    if !head.starts_with(magic) {
        return Err(bag_err(
            path,
            "not a ROS 1 bag (no `#ROSBAG V2.0` line; version 1.2 bags need `rosbag fix`)",
        ));
    }
    let key = b"index_pos=";
    let at = head
        .windows(key.len())
        .position(|w| w == key)
        .ok_or_else(|| bag_err(path, "the bag header has no index_pos"))?;
    let v = head
        .get(at + key.len()..at + key.len() + 8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .ok_or_else(|| bag_err(path, "the bag header is cut short"))?;
    Ok((u64::from_le_bytes(v), len))
}

fn walk_ros1(path: &Path, f: &mut Visit<'_>) -> Result<()> {
    use rosbag::{ChunkRecord, IndexRecord, MessageRecord, RosBag};
    // rosbag slices the file at index_pos; check it lies inside first.
    let (index_pos, len) = ros1_index_pos(path)?;
    if index_pos == 0 || index_pos >= len {
        return Err(bag_err(
            path,
            format!(
                "the bag is truncated or was never closed (its index should start at byte \
                 {index_pos}, the file has {len}); `rosbag reindex` rebuilds it"
            ),
        ));
    }
    let bag = RosBag::new(path).map_err(|e| bag_err(path, e.to_string()))?;
    let bad = |e: rosbag::Error| bag_err(path, format!("truncated or corrupt: {e}"));
    let mut topics: std::collections::HashMap<u32, Topic> = Default::default();
    for rec in bag.index_records() {
        if let IndexRecord::Connection(c) = rec.map_err(bad)? {
            topics.insert(
                c.id,
                Topic {
                    name: c.topic.to_string(),
                    msgtype: c.tp.to_string(),
                    encoding: Encoding::Ros1,
                },
            );
        }
    }
    for rec in bag.chunk_records() {
        let ChunkRecord::Chunk(chunk) = rec.map_err(bad)? else {
            continue;
        };
        for m in chunk.messages() {
            let MessageRecord::MessageData(m) = m.map_err(bad)? else {
                continue;
            };
            let topic = topics.get(&m.conn_id).ok_or_else(|| {
                bag_err(
                    path,
                    format!("a message on undeclared connection {}", m.conn_id),
                )
            })?;
            if f(topic, m.data)? == Flow::Stop {
                return Ok(());
            }
        }
    }
    Ok(())
}

fn walk_sqlite(path: &Path, f: &mut Visit<'_>) -> Result<Flow> {
    use rusqlite::{Connection, OpenFlags};
    let db = |e: rusqlite::Error| bag_err(path, format!("sqlite3: {e}"));
    let conn = Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY).map_err(db)?;
    let mut topics: std::collections::HashMap<i64, Topic> = Default::default();
    {
        let mut q = conn
            .prepare("SELECT id, name, type, serialization_format FROM topics")
            .map_err(db)?;
        let mut rows = q.query([]).map_err(db)?;
        while let Some(r) = rows.next().map_err(db)? {
            let fmt: String = r.get(3).map_err(db)?;
            let encoding = match fmt.as_str() {
                "cdr" => Encoding::Cdr,
                "ros1" => Encoding::Ros1,
                _ => Encoding::Cdr,
            };
            let msgtype: String = r.get(2).map_err(db)?;
            topics.insert(
                r.get(0).map_err(db)?,
                Topic {
                    name: r.get(1).map_err(db)?,
                    msgtype: normalise_type(&msgtype),
                    encoding,
                },
            );
        }
    }
    let mut q = conn
        .prepare("SELECT topic_id, data FROM messages ORDER BY timestamp, id")
        .map_err(db)?;
    let mut rows = q.query([]).map_err(db)?;
    while let Some(r) = rows.next().map_err(db)? {
        let id: i64 = r.get(0).map_err(db)?;
        let topic = topics
            .get(&id)
            .ok_or_else(|| bag_err(path, format!("a message on undeclared topic id {id}")))?;
        let data = r
            .get_ref(1)
            .map_err(db)?
            .as_blob()
            .map_err(|e| bag_err(path, e.to_string()))?;
        if f(topic, data)? == Flow::Stop {
            return Ok(Flow::Stop);
        }
    }
    Ok(Flow::Continue)
}

fn walk_mcap(path: &Path, f: &mut Visit<'_>) -> Result<Flow> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    // SAFETY: the map is read-only and lives only for this walk; a recording that another
    // program truncates while it is read is outside what any reader can promise.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    let bad = |e: mcap::McapError| bag_err(path, format!("truncated or corrupt MCAP: {e}"));
    let stream = mcap::MessageStream::new(&map).map_err(bad)?;
    let mut topics: std::collections::HashMap<u16, Topic> = Default::default();
    for m in stream {
        let m = m.map_err(bad)?;
        let topic = topics.entry(m.channel.id).or_insert_with(|| Topic {
            name: m.channel.topic.clone(),
            msgtype: m
                .channel
                .schema
                .as_ref()
                .map_or_else(String::new, |s| normalise_type(&s.name)),
            encoding: if m.channel.message_encoding == "ros1" {
                Encoding::Ros1
            } else {
                Encoding::Cdr
            },
        });
        if f(topic, &m.data)? == Flow::Stop {
            return Ok(Flow::Stop);
        }
    }
    Ok(Flow::Continue)
}
