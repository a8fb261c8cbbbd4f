//! Opening recordings, judging their health, and streaming their messages in file order.
//!
//! A complete file has its summary (schemas, channels, statistics, chunk indexes) and footer. A file
//! whose writer was killed has neither: it reports [`Health::NoSummary`] if it ends cleanly at a
//! record boundary or [`Health::Truncated`] if it ends in the middle of a record, and still serves
//! every message up to the last complete chunk. Every file is read chunk by chunk
//! ([`crate::walk`]): a chunk that does not decode is skipped as a [`Damage`] with its byte range
//! and the chunks after it are still served; a summary that is unreadable or disagrees with the
//! data is [`Health::SummaryDamaged`], and the data is read without it. Files that are not MCAP,
//! or are MCAP of another profile, are refused with an error that says so.
//!
//! Messages are streamed from disk (one chunk in memory at a time), never loaded whole; opening a
//! file reads it once to find its damage.

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{Read, Seek};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

use crate::schemas::PROFILE;
pub use crate::walk::Damage;
use crate::walk::{End, Item, Walker};

// The underlying error is part of each message, not a `source()`: chained printing ({:#})
// would show it twice.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("cannot open {path}: {cause}")]
    Open {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap { path: PathBuf },
    #[error("{path} is truncated before its MCAP header: nothing in it is readable")]
    NoHeader { path: PathBuf },
    #[error(
        "{path} is an MCAP file of profile {found:?}, not a sketchgrasp recording (profile {expected:?})"
    )]
    WrongProfile {
        path: PathBuf,
        found: String,
        expected: &'static str,
    },
    #[error("{path}: the summary section is damaged: {cause}")]
    BadSummary {
        path: PathBuf,
        cause: mcap::McapError,
    },
    #[error("{path} is truncated: it ends inside a record that starts at byte {at} ({reason}); the messages before it were readable")]
    Truncated {
        path: PathBuf,
        at: u64,
        reason: String,
    },
    #[error("reading {path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
}

/// What state a recording file is in.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Health {
    /// Summary and footer present: indexed and complete.
    Complete,
    /// No summary; the data ends at a record boundary (the writer stopped between chunks, or wrote
    /// no summary). Every message is readable.
    NoSummary,
    /// The file ends inside a record (the writer was killed mid-chunk, or the file was cut).
    /// Messages up to the last complete chunk are readable.
    Truncated { reason: String },
    /// The file has a footer, but its summary does not read or disagrees with the data (a bad
    /// chunk index, wrong statistics); the data was read without it.
    SummaryDamaged { reason: String },
}

impl fmt::Display for Health {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Health::Complete => write!(f, "complete (summary and index present)"),
            Health::NoSummary => write!(
                f,
                "no summary (the recorder did not finish); recovered by a linear scan, all messages readable"
            ),
            Health::Truncated { reason } => write!(
                f,
                "truncated ({reason}); recovered by a linear scan up to the last complete chunk"
            ),
            Health::SummaryDamaged { reason } => write!(
                f,
                "summary damaged ({reason}); every chunk recovered by a linear scan"
            ),
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Accept MCAP files of any profile (for `info` on foreign files); replay never sets this.
    pub any_profile: bool,
}

/// Per-topic facts, from the summary or from a linear scan.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TopicInfo {
    pub topic: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    pub count: u64,
}

/// What `sketchgrasp info` prints.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Info {
    pub path: PathBuf,
    pub size_bytes: u64,
    pub profile: String,
    pub library: String,
    pub health: Health,
    pub message_count: u64,
    /// Log times of the first and last message, ns; `None` for a file without messages.
    pub time_range_ns: Option<(u64, u64)>,
    pub chunk_count: Option<usize>,
    pub compression: Vec<String>,
    pub topics: Vec<TopicInfo>,
    /// Byte ranges that could not be read (damaged chunks); their messages are not counted.
    pub damaged: Vec<Damage>,
}

impl Info {
    pub fn duration_ns(&self) -> u64 {
        self.time_range_ns.map_or(0, |(a, b)| b - a)
    }
}

fn fmt_bytes(n: u64) -> String {
    if n >= 1 << 20 {
        format!("{:.2} MiB", n as f64 / (1u64 << 20) as f64)
    } else if n >= 1 << 10 {
        format!("{:.1} KiB", n as f64 / 1024.0)
    } else {
        format!("{n} B")
    }
}

impl fmt::Display for Info {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "file:        {}", self.path.display())?;
        writeln!(
            f,
            "size:        {} ({} bytes)",
            fmt_bytes(self.size_bytes),
            self.size_bytes
        )?;
        let note = if self.profile == PROFILE {
            ""
        } else {
            " (not a sketchgrasp recording: replay refuses it)"
        };
        writeln!(f, "profile:     {:?}{note}", self.profile)?;
        writeln!(f, "library:     {}", self.library)?;
        if self.damaged.is_empty() || self.health != Health::Complete {
            writeln!(f, "state:       {}", self.health)?;
        } else {
            writeln!(
                f,
                "state:       damaged (summary and index present, {} range(s) unreadable; \
                 the counts below are what was read)",
                self.damaged.len()
            )?;
        }
        if !self.damaged.is_empty() {
            let lost: u64 = self.damaged.iter().map(|d| d.end - d.start).sum();
            writeln!(
                f,
                "damaged:     {} range(s), {lost} bytes lost; every other chunk was read",
                self.damaged.len()
            )?;
            for d in &self.damaged {
                writeln!(f, "  {d}")?;
            }
        }
        writeln!(f, "messages:    {}", self.message_count)?;
        match self.time_range_ns {
            Some((a, b)) => writeln!(
                f,
                "duration:    {:.3} s (log time {a} .. {b} ns)",
                (b - a) as f64 * 1e-9
            )?,
            None => writeln!(f, "duration:    0 s (no messages)")?,
        }
        if let Some(n) = self.chunk_count {
            let comp = if self.compression.is_empty() {
                "none".to_string()
            } else {
                self.compression.join(", ")
            };
            writeln!(f, "chunks:      {n} (compression: {comp})")?;
        }
        let tw = self
            .topics
            .iter()
            .map(|t| t.topic.len())
            .max()
            .unwrap_or(5)
            .max(5);
        let sw = self
            .topics
            .iter()
            .map(|t| t.schema_name.len())
            .max()
            .unwrap_or(6)
            .max(6);
        writeln!(f, "topics:      {}", self.topics.len())?;
        writeln!(
            f,
            "  {:<tw$}  {:>8}  {:<sw$}  encoding",
            "topic", "messages", "schema"
        )?;
        for t in &self.topics {
            writeln!(
                f,
                "  {:<tw$}  {:>8}  {:<sw$}  {} ({})",
                t.topic, t.count, t.schema_name, t.message_encoding, t.schema_encoding
            )?;
        }
        Ok(())
    }
}

#[derive(Clone, Debug, Default)]
struct ScanStats {
    channels: BTreeMap<u16, (Arc<mcap::Channel<'static>>, u64)>,
    message_count: u64,
    time_range: Option<(u64, u64)>,
    /// Offsets of the chunks found, decoded or not, and the compressions of those decoded.
    chunks: Vec<u64>,
    compression: Vec<String>,
    damaged: Vec<Damage>,
}

/// An opened recording file; see the module docs.
pub struct Recording {
    path: PathBuf,
    size: u64,
    profile: String,
    library: String,
    summary: Option<mcap::Summary>,
    health: Health,
    scan: ScanStats,
}

/// Reads the MCAP header record after the magic: opcode 0x01, u64 length, then two u32-prefixed
/// strings (profile, library).
fn read_header(path: &Path, file: &mut File) -> Result<(String, String), ReadError> {
    let mut head = vec![0u8; 8 + 1 + 8];
    let got = read_up_to(file, &mut head).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        cause: source,
    })?;
    if got < 8 || &head[..8] != mcap::MAGIC {
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    if got < head.len() || head[8] != 0x01 {
        return Err(ReadError::NoHeader {
            path: path.to_path_buf(),
        });
    }
    let len = u64::from_le_bytes(head[9..17].try_into().unwrap_or_default());
    // A header is two short strings; a huge length means garbage, not a header.
    if len > 1 << 20 {
        return Err(ReadError::NoHeader {
            path: path.to_path_buf(),
        });
    }
    let mut body = vec![0u8; len as usize];
    let got = read_up_to(file, &mut body).map_err(|source| ReadError::Io {
        path: path.to_path_buf(),
        cause: source,
    })?;
    let no_header = || ReadError::NoHeader {
        path: path.to_path_buf(),
    };
    if got < body.len() {
        return Err(no_header());
    }
    let mut at = 0usize;
    let mut string = || -> Option<String> {
        let n = u32::from_le_bytes(body.get(at..at + 4)?.try_into().ok()?) as usize;
        let s = String::from_utf8_lossy(body.get(at + 4..at + 4 + n)?).into_owned();
        at += 4 + n;
        Some(s)
    };
    let profile = string().ok_or_else(no_header)?;
    let library = string().ok_or_else(no_header)?;
    Ok((profile, library))
}

fn read_up_to(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

fn ends_with_magic(file: &mut File, size: u64) -> std::io::Result<bool> {
    if size < 16 {
        return Ok(false);
    }
    file.seek(std::io::SeekFrom::Start(size - 8))?;
    let mut tail = [0u8; 8];
    file.read_exact(&mut tail)?;
    Ok(tail == mcap::MAGIC)
}

/// The most of a summary section read into memory (an hour's recording has well under 1 MiB).
const MAX_SUMMARY_BYTES: u64 = 256 << 20;

/// The footer's summary section, checked record by record ([`Walker::summary_fits`]) before the
/// mcap crate reads it; the error says what does not fit.
fn summary_fits(file: &File, size: u64) -> Result<(), String> {
    use std::os::unix::fs::FileExt;
    const FOOTER: u64 = 1 + 8 + 20; // opcode, length, summary start, summary offset start, CRC
    let Some(footer_at) = size.checked_sub(8 + FOOTER).filter(|&at| at >= 8) else {
        return Err("it is too short for a footer".into());
    };
    let mut footer = [0u8; FOOTER as usize];
    file.read_exact_at(&mut footer, footer_at)
        .map_err(|e| format!("its footer does not read: {e}"))?;
    if footer[0] != mcap::records::op::FOOTER {
        return Err("no footer record stands before the closing magic".into());
    }
    let start = u64::from_le_bytes(footer[9..17].try_into().unwrap_or_default());
    if start == 0 {
        return Ok(()); // no summary section
    }
    if start < 8 || start > footer_at {
        return Err(format!(
            "its footer puts the summary at byte {start}, outside the file's records"
        ));
    }
    if footer_at - start > MAX_SUMMARY_BYTES {
        return Err(format!(
            "its summary section would be {} bytes, more than the {MAX_SUMMARY_BYTES} read",
            footer_at - start
        ));
    }
    let mut section = vec![0u8; (footer_at - start) as usize];
    file.read_exact_at(&mut section, start)
        .map_err(|e| format!("its summary section does not read: {e}"))?;
    if !Walker::summary_fits(&section) {
        return Err(format!(
            "a record of its summary section (bytes {start}..{footer_at}) runs past its length"
        ));
    }
    Ok(())
}

fn read_summary(file: &mut File, size: u64) -> mcap::McapResult<Option<mcap::Summary>> {
    let mut reader =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

impl Recording {
    /// Opens a sketchgrasp recording (a finished `.mcap` or a left-behind `.mcap.active`).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReadError> {
        Self::open_with(path, ReadOptions::default())
    }

    pub fn open_with(path: impl AsRef<Path>, options: ReadOptions) -> Result<Self, ReadError> {
        let path = path.as_ref().to_path_buf();
        let io = |source| ReadError::Io {
            path: path.clone(),
            cause: source,
        };
        let mut file = File::open(&path).map_err(|source| ReadError::Open {
            path: path.clone(),
            cause: source,
        })?;
        let size = file.metadata().map_err(io)?.len();
        let (profile, library) = read_header(&path, &mut file)?;
        if !options.any_profile && profile != PROFILE {
            return Err(ReadError::WrongProfile {
                path,
                found: profile,
                expected: PROFILE,
            });
        }
        let mut summary = None;
        let mut summary_problem = None;
        if ends_with_magic(&mut file, size).map_err(io)? {
            // A summary that does not read is damage, not a reason to refuse the data.
            match summary_fits(&file, size) {
                Err(problem) => summary_problem = Some(problem),
                Ok(()) => match read_summary(&mut file, size) {
                    Ok(s) => summary = s,
                    Err(e) => summary_problem = Some(format!("it does not read: {e}")),
                },
            }
        }
        let mut rec = Self {
            path,
            size,
            profile,
            library,
            health: Health::Complete,
            summary,
            scan: ScanStats::default(),
        };
        rec.walk_all(summary_problem)?;
        Ok(rec)
    }

    fn walker(&self) -> Result<Walker, ReadError> {
        let file = File::open(&self.path).map_err(|source| ReadError::Open {
            path: self.path.clone(),
            cause: source,
        })?;
        Ok(Walker::new(file, self.size, self.summary.as_ref()))
    }

    /// Reads every chunk once: what the file holds, what is damaged, where it stops.
    fn walk_all(&mut self, summary_problem: Option<String>) -> Result<(), ReadError> {
        let mut stats = ScanStats::default();
        let mut walk = self.walker()?;
        for item in walk.by_ref() {
            match item {
                Item::Message(m) => {
                    stats.message_count += 1;
                    stats.time_range = Some(match stats.time_range {
                        None => (m.log_time, m.log_time),
                        Some((a, b)) => (a.min(m.log_time), b.max(m.log_time)),
                    });
                    stats
                        .channels
                        .entry(m.channel.id)
                        .or_insert_with(|| (m.channel.clone(), 0))
                        .1 += 1;
                }
                Item::Chunk {
                    offset,
                    compression,
                } => {
                    stats.chunks.push(offset);
                    if !compression.is_empty() && !stats.compression.contains(&compression) {
                        stats.compression.push(compression);
                    }
                }
                Item::Damaged(d) => stats.damaged.push(d),
            }
        }
        stats.compression.sort();
        let problem = summary_problem.or_else(|| {
            let s = self.summary.as_ref()?;
            let mut indexed: Vec<u64> = s
                .chunk_indexes
                .iter()
                .map(|c| c.chunk_start_offset)
                .collect();
            indexed.sort_unstable();
            let counted = s.stats.as_ref().map(|st| st.message_count);
            if indexed != stats.chunks {
                Some(format!(
                    "its index lists {} chunk(s), the data holds {} at other offsets",
                    indexed.len(),
                    stats.chunks.len()
                ))
            } else if stats.damaged.is_empty() && counted.is_some_and(|n| n != stats.message_count)
            {
                Some(format!(
                    "its statistics count {} messages, the data holds {}",
                    counted.unwrap_or(0),
                    stats.message_count
                ))
            } else {
                None
            }
        });
        self.health = match (walk.end(), problem) {
            (Some(End::Truncated { at, reason }), _) => Health::Truncated {
                reason: format!("a record at byte {at}: {reason}"),
            },
            (_, Some(reason)) => Health::SummaryDamaged { reason },
            _ if self.summary.is_some() => Health::Complete,
            _ => Health::NoSummary,
        };
        self.scan = stats;
        Ok(())
    }

    /// The byte ranges that could not be read (damaged chunks), in file order.
    pub fn damaged(&self) -> &[Damage] {
        &self.scan.damaged
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn health(&self) -> &Health {
        &self.health
    }

    pub fn profile(&self) -> &str {
        &self.profile
    }

    /// Every message in file order (which the writer guarantees is log-time order), damaged
    /// chunks skipped (see [`Recording::damaged`]). On a truncated file the last item is a
    /// [`ReadError::Truncated`]; callers that replay what is readable stop there.
    pub fn messages(&self) -> Result<Messages, ReadError> {
        Ok(Messages {
            inner: self.walker()?,
            path: self.path.clone(),
            done: false,
        })
    }

    /// The topics of the file, sorted by name.
    pub fn topics(&self) -> Vec<TopicInfo> {
        let info = |c: &mcap::Channel<'_>, count: u64| TopicInfo {
            topic: c.topic.clone(),
            schema_name: c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            schema_encoding: c
                .schema
                .as_ref()
                .map(|s| s.encoding.clone())
                .unwrap_or_default(),
            message_encoding: c.message_encoding.clone(),
            count,
        };
        let mut topics: Vec<TopicInfo> = match (self.summary_trusted(), &self.scan) {
            (Some(s), _) => s
                .channels
                .values()
                .map(|c| {
                    let n = s
                        .stats
                        .as_ref()
                        .and_then(|st| st.channel_message_counts.get(&c.id).copied())
                        .unwrap_or(0);
                    info(c, n)
                })
                .collect(),
            (None, scan) => scan.channels.values().map(|(c, n)| info(c, *n)).collect(),
        };
        topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        topics
    }

    pub fn info(&self) -> Info {
        let (message_count, time_range_ns, chunk_count, compression) =
            match (self.summary_trusted(), &self.scan) {
                (Some(s), _) => {
                    let stats = s.stats.as_ref();
                    let count = stats.map_or(0, |st| st.message_count);
                    let range = stats
                        .filter(|st| st.message_count > 0)
                        .map(|st| (st.message_start_time, st.message_end_time));
                    let mut comp: Vec<String> = s
                        .chunk_indexes
                        .iter()
                        .map(|c| c.compression.clone())
                        .filter(|c| !c.is_empty())
                        .collect();
                    comp.sort();
                    comp.dedup();
                    (count, range, Some(s.chunk_indexes.len()), comp)
                }
                (None, scan) => (
                    scan.message_count,
                    scan.time_range,
                    (self.summary.is_some() || !scan.damaged.is_empty())
                        .then_some(scan.chunks.len() + scan.damaged.len()),
                    scan.compression.clone(),
                ),
            };
        Info {
            path: self.path.clone(),
            size_bytes: self.size,
            profile: self.profile.clone(),
            library: self.library.clone(),
            health: self.health.clone(),
            message_count,
            time_range_ns,
            chunk_count,
            compression,
            topics: self.topics(),
            damaged: self.scan.damaged.clone(),
        }
    }

    /// The summary, where it agrees with the data and nothing was lost.
    fn summary_trusted(&self) -> Option<&mcap::Summary> {
        self.summary
            .as_ref()
            .filter(|_| self.health == Health::Complete && self.scan.damaged.is_empty())
    }
}

/// Streams a recording's messages; see [`Recording::messages`].
pub struct Messages {
    inner: Walker,
    path: PathBuf,
    done: bool,
}

impl Iterator for Messages {
    type Item = Result<mcap::Message<'static>, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        loop {
            match self.inner.next() {
                Some(Item::Message(m)) => return Some(Ok(m)),
                Some(Item::Chunk { .. } | Item::Damaged(_)) => {}
                None => {
                    self.done = true;
                    return match self.inner.end() {
                        Some(End::Truncated { at, reason }) => Some(Err(ReadError::Truncated {
                            path: self.path.clone(),
                            at: *at,
                            reason: reason.clone(),
                        })),
                        _ => None,
                    };
                }
            }
        }
    }
}
