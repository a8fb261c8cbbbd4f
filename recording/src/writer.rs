//! The MCAP writer: chunked, indexed, zstd-compressed, one file or a numbered series of them.
//!
//! A file is written as `NAME.mcap.active` and renamed to `NAME.mcap` once its summary and footer
//! are on disk, so a finished name always means a complete, indexed file; a `.active` file left
//! behind means the writer was killed (the reader recovers what it holds). Log times must never go
//! backwards across the whole recording: a reader relies on file order being time order, and
//! replay paces by it. With `Split`, a new file starts at the first message past the size or
//! duration limit; the names become `NAME_0000.mcap`, `NAME_0001.mcap`, ...
//!
//! Compression runs on the calling thread (no zstd worker threads) so the output is a pure function
//! of the messages written: record the same messages twice and the files are byte-identical.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::schemas::{Encoded, SchemaDef, SchemaKind, META_PART, META_SERVICE, PROFILE};

/// When to start the next file of a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// After a file reaches this many bytes (checked at chunk boundaries).
    Bytes(u64),
    /// After this many nanoseconds of log time.
    DurationNs(u64),
}

#[derive(Clone, Debug)]
pub struct WriterOptions {
    pub split: Option<Split>,
    /// Uncompressed bytes per chunk; smaller chunks lose less on a crash and split sizes closer.
    pub chunk_size: u64,
    /// zstd level (0 = zstd's default, 3).
    pub compression_level: u32,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            split: None,
            chunk_size: 1024 * 1024,
            compression_level: 0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing {path}: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("cannot rename {from} to {to}: {source}")]
    Rename {
        from: PathBuf,
        to: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "time went backwards on topic {topic}: log time {got} ns is before the previous message's {previous} ns"
    )]
    TimeWentBackwards {
        topic: String,
        previous: u64,
        got: u64,
    },
    #[error("topic {topic} was opened with schema {existing} and is now written with {new}")]
    SchemaConflict {
        topic: String,
        existing: String,
        new: String,
    },
    #[error("the output path {0} must end in .mcap")]
    BadExtension(PathBuf),
    #[error("invalid option: {0}")]
    InvalidOption(String),
    #[error("the recording is already finished")]
    Finished,
}

/// A `Write + Seek` that counts how far into the file it has written, for size-based splitting.
struct Counting {
    inner: BufWriter<File>,
    pos: u64,
    /// Shared with the segment, which cannot reach into the `mcap::Writer` that owns this.
    end: Arc<AtomicU64>,
}

impl Write for Counting {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.end.fetch_max(self.pos, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for Counting {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        Ok(self.pos)
    }
}

struct Segment {
    writer: mcap::Writer<Counting>,
    active: PathBuf,
    path: PathBuf,
    channels: HashMap<String, u16>,
    schemas: HashMap<SchemaKind, u16>,
    first_log_time: Option<u64>,
    sequence: u32,
    bytes: Arc<AtomicU64>,
}

/// Writes a recording; see the module docs for the file contract.
pub struct McapWriter {
    base: PathBuf,
    options: WriterOptions,
    segment: Option<Segment>,
    next_index: usize,
    finished: Vec<PathBuf>,
    last_log_time: Option<u64>,
    topic_schemas: HashMap<String, SchemaKind>,
    schema_defs: HashMap<SchemaKind, SchemaDef>,
    done: bool,
}

/// `NAME.mcap` → `NAME.mcap.active`.
pub fn active_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".active");
    PathBuf::from(s)
}

impl McapWriter {
    /// Starts a recording at `path` (which must end in `.mcap`); nothing is created until the first
    /// message, so a recording of nothing leaves no file.
    pub fn create(path: impl Into<PathBuf>, options: WriterOptions) -> Result<Self, WriteError> {
        let base = path.into();
        if base.extension().and_then(|e| e.to_str()) != Some("mcap") {
            return Err(WriteError::BadExtension(base));
        }
        match options.split {
            Some(Split::Bytes(0)) | Some(Split::DurationNs(0)) => {
                return Err(WriteError::InvalidOption(
                    "a split size or duration must be greater than zero".into(),
                ))
            }
            _ => {}
        }
        if options.chunk_size == 0 {
            return Err(WriteError::InvalidOption(
                "the chunk size must be greater than zero".into(),
            ));
        }
        Ok(Self {
            base,
            options,
            segment: None,
            next_index: 0,
            finished: Vec::new(),
            last_log_time: None,
            topic_schemas: HashMap::new(),
            schema_defs: HashMap::new(),
            done: false,
        })
    }

    fn segment_path(&self, index: usize) -> PathBuf {
        if self.options.split.is_none() {
            return self.base.clone();
        }
        let stem = self
            .base
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        self.base.with_file_name(format!("{stem}_{index:04}.mcap"))
    }

    fn open_segment(&mut self) -> Result<(), WriteError> {
        let path = self.segment_path(self.next_index);
        self.next_index += 1;
        let active = active_path(&path);
        let file = File::create(&active).map_err(|source| WriteError::Create {
            path: active.clone(),
            source,
        })?;
        let split_bytes = match self.options.split {
            Some(Split::Bytes(b)) => b,
            _ => u64::MAX,
        };
        // Chunks close often enough that a size split lands near its limit.
        let chunk_size = self.options.chunk_size.min((split_bytes / 4).max(4096));
        let bytes = Arc::new(AtomicU64::new(0));
        let writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(self.options.compression_level)
            .compression_threads(0)
            .chunk_size(Some(chunk_size))
            .create(Counting {
                inner: BufWriter::new(file),
                pos: 0,
                end: bytes.clone(),
            })
            .map_err(|source| WriteError::Mcap {
                path: active.clone(),
                source,
            })?;
        self.segment = Some(Segment {
            writer,
            active,
            path,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            first_log_time: None,
            sequence: 0,
            bytes,
        });
        Ok(())
    }

    fn finish_segment(&mut self) -> Result<(), WriteError> {
        let Some(mut seg) = self.segment.take() else {
            return Ok(());
        };
        let mcap_err = |source| WriteError::Mcap {
            path: seg.active.clone(),
            source,
        };
        seg.writer.finish().map_err(mcap_err)?;
        let mut inner = seg.writer.into_inner();
        inner
            .flush()
            .and_then(|()| inner.inner.get_ref().sync_all())
            .map_err(|e| WriteError::Mcap {
                path: seg.active.clone(),
                source: e.into(),
            })?;
        std::fs::rename(&seg.active, &seg.path).map_err(|source| WriteError::Rename {
            from: seg.active.clone(),
            to: seg.path.clone(),
            source,
        })?;
        self.finished.push(seg.path);
        Ok(())
    }

    fn should_split(&self, seg: &Segment, log_time: u64) -> bool {
        match self.options.split {
            Some(Split::Bytes(limit)) => seg.writer_bytes() >= limit,
            Some(Split::DurationNs(d)) => seg
                .first_log_time
                .is_some_and(|t0| log_time.saturating_sub(t0) >= d),
            None => false,
        }
    }

    /// Writes one message. `log_time` is when the recorder received it (ns since the Unix epoch)
    /// and must not be earlier than the previous message's; `publish_time` when it was sent.
    pub fn write(
        &mut self,
        msg: &Encoded,
        log_time: u64,
        publish_time: u64,
    ) -> Result<(), WriteError> {
        if self.done {
            return Err(WriteError::Finished);
        }
        if let Some(previous) = self.last_log_time {
            if log_time < previous {
                return Err(WriteError::TimeWentBackwards {
                    topic: msg.topic.to_string(),
                    previous,
                    got: log_time,
                });
            }
        }
        match self.topic_schemas.get(msg.topic) {
            Some(&existing) if existing != msg.schema => {
                return Err(WriteError::SchemaConflict {
                    topic: msg.topic.to_string(),
                    existing: self.schema_def(existing).name.clone(),
                    new: self.schema_def(msg.schema).name.clone(),
                })
            }
            Some(_) => {}
            None => {
                self.topic_schemas.insert(msg.topic.to_string(), msg.schema);
            }
        }
        if let Some(seg) = &self.segment {
            if self.should_split(seg, log_time) {
                self.finish_segment()?;
            }
        }
        if self.segment.is_none() {
            self.open_segment()?;
        }
        self.last_log_time = Some(log_time);
        let def = self.schema_def(msg.schema).clone();
        let Some(seg) = self.segment.as_mut() else {
            return Err(WriteError::Finished);
        };
        let path = seg.active.clone();
        let mcap_err = |source| WriteError::Mcap {
            path: path.clone(),
            source,
        };
        let channel_id = match seg.channels.get(msg.topic) {
            Some(&id) => id,
            None => {
                let schema_id = match seg.schemas.get(&msg.schema) {
                    Some(&id) => id,
                    None => {
                        let id = seg
                            .writer
                            .add_schema(&def.name, &def.encoding, &def.data)
                            .map_err(mcap_err)?;
                        seg.schemas.insert(msg.schema, id);
                        id
                    }
                };
                let metadata = BTreeMap::from([
                    (META_SERVICE.to_string(), msg.service.to_string()),
                    (META_PART.to_string(), msg.part.to_string()),
                ]);
                let id = seg
                    .writer
                    .add_channel(schema_id, msg.topic, &def.message_encoding, &metadata)
                    .map_err(mcap_err)?;
                seg.channels.insert(msg.topic.to_string(), id);
                id
            }
        };
        seg.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: seg.sequence,
                    log_time,
                    publish_time,
                },
                &msg.data,
            )
            .map_err(mcap_err)?;
        seg.sequence = seg.sequence.wrapping_add(1);
        seg.first_log_time.get_or_insert(log_time);
        Ok(())
    }

    fn schema_def(&mut self, kind: SchemaKind) -> &SchemaDef {
        self.schema_defs.entry(kind).or_insert_with(|| kind.def())
    }

    /// Ends the current chunk so everything written so far survives a crash (at some cost in
    /// compression). The recorder calls this periodically.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        if let Some(seg) = self.segment.as_mut() {
            seg.writer.flush().map_err(|source| WriteError::Mcap {
                path: seg.active.clone(),
                source,
            })?;
        }
        Ok(())
    }

    /// Paths of the files finished so far.
    pub fn finished_paths(&self) -> &[PathBuf] {
        &self.finished
    }

    /// Writes the summary and footer, renames the file(s) into place and returns their paths.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, WriteError> {
        self.finish_segment()?;
        self.done = true;
        Ok(std::mem::take(&mut self.finished))
    }

    /// Stops without a summary, as a killed recorder would: the `.active` file stays behind.
    /// Only for tests of the reader's recovery.
    #[doc(hidden)]
    pub fn abandon(mut self) -> Option<PathBuf> {
        self.done = true;
        let seg = self.segment.take()?;
        let mut inner = seg.writer.into_inner();
        let _ = inner.flush();
        Some(seg.active)
    }
}

impl Segment {
    /// Bytes on disk so far: finished chunks only, the open chunk is still in memory.
    fn writer_bytes(&self) -> u64 {
        self.bytes.load(Ordering::Relaxed)
    }
}

impl Drop for McapWriter {
    fn drop(&mut self) {
        // A writer dropped without `finish` (an error path, a panic elsewhere) still completes its
        // file: a finished file beats a recovered one.
        if !self.done {
            let _ = self.finish_segment();
        }
    }
}
