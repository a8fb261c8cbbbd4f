//! The data section of an MCAP file, record by record, surviving damage: a chunk that does not
//! decode (a flipped byte fails its CRC, a cut or garbled length, a bad header) is skipped as
//! one [`Damage`] with its byte range, and reading goes on at the next chunk that decodes; the
//! chunk indexes are not needed for this, so a damaged summary loses nothing either.
//!
//! Only one record is in memory at a time; a record longer than [`MAX_RECORD`] is damage.

use std::collections::VecDeque;
use std::fs::File;
use std::os::unix::fs::FileExt;

use mcap::read::ChannelAccumulator;
use mcap::records::{op, Record};

/// The longest record read (the recorder writes chunks of a few MiB).
pub const MAX_RECORD: u64 = 1 << 30;

/// A byte range of a recording that could not be read, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damage {
    /// First and one-past-last byte lost.
    pub start: u64,
    pub end: u64,
    pub reason: String,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "bytes {}..{} ({} bytes): {}",
            self.start,
            self.end,
            self.end - self.start,
            self.reason
        )
    }
}

/// How the data section ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum End {
    /// A data-end or footer record, or the end of the file at a record boundary.
    Clean { footer: bool },
    /// The file ends inside a record starting at `at`.
    Truncated { at: u64, reason: String },
}

/// One step of the walk.
pub enum Item {
    Message(mcap::Message<'static>),
    /// A chunk start found (its byte offset), decoded or not.
    Chunk {
        offset: u64,
        compression: String,
    },
    Damaged(Damage),
}

pub struct Walker {
    file: File,
    size: u64,
    pos: u64,
    channels: ChannelAccumulator<'static>,
    pending: VecDeque<Item>,
    end: Option<End>,
}

const RECORD_HEAD: u64 = 9;

impl Walker {
    /// Starts after the magic bytes; schemas and channels of the summary (when it was readable)
    /// are known from the start, so a damaged chunk that defined them loses no other chunk.
    pub fn new(file: File, size: u64, summary: Option<&mcap::Summary>) -> Self {
        Walker {
            file,
            size,
            pos: mcap::MAGIC.len() as u64,
            channels: summary
                .map(ChannelAccumulator::from_summary)
                .unwrap_or_default(),
            pending: VecDeque::new(),
            end: None,
        }
    }

    /// How the data ended; `None` until the walk has returned its last item.
    pub fn end(&self) -> Option<&End> {
        self.end.as_ref()
    }

    fn read_at(&self, at: u64, len: u64) -> std::io::Result<Vec<u8>> {
        let mut buf = vec![0u8; len as usize];
        self.file.read_exact_at(&mut buf, at)?;
        Ok(buf)
    }

    /// The record at `at`: opcode and body, or why it is not readable. `Ok(None)`: it runs past
    /// the end of the file.
    fn record_at(&self, at: u64) -> Result<Option<(u8, Vec<u8>)>, String> {
        if at + RECORD_HEAD > self.size {
            return Ok(None);
        }
        let head = self.read_at(at, RECORD_HEAD).map_err(|e| e.to_string())?;
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        if len > MAX_RECORD {
            return Err(format!(
                "record length {len} is above the limit of {MAX_RECORD}"
            ));
        }
        if at + RECORD_HEAD + len > self.size {
            return Ok(None);
        }
        let body = self
            .read_at(at + RECORD_HEAD, len)
            .map_err(|e| e.to_string())?;
        Ok(Some((head[0], body)))
    }

    /// Whether every length-prefixed string and byte array in a record stays inside its body
    /// (the parser allocates what a length says before reading: a 4 GiB string length in a
    /// 50-byte record aborted on memory, found by fuzzing). Checked for the records this walk
    /// parses; the records of an uncompressed chunk are checked one by one.
    fn lengths_fit(opcode: u8, body: &[u8]) -> bool {
        let u32_at = |at: usize| -> Option<usize> {
            Some(u32::from_le_bytes(body.get(at..at + 4)?.try_into().ok()?) as usize)
        };
        // Skips `n` length-prefixed fields starting at `at`; the end, if they fit.
        let fields = |mut at: usize, n: usize| -> Option<usize> {
            for _ in 0..n {
                at = at.checked_add(4)?.checked_add(u32_at(at)?)?;
                if at > body.len() {
                    return None;
                }
            }
            Some(at)
        };
        // A string map at `at`: a u32 byte length, then key and value strings, each pair inside
        // it (the parser allocates each string's length too).
        let map_fits = |at: usize| -> bool {
            let Some(end) = u32_at(at).and_then(|n| (at + 4).checked_add(n)) else {
                return false;
            };
            let mut p = at + 4;
            // The parser reads a key and then a value, so both must lie inside the map.
            while p < end && end <= body.len() {
                for _ in 0..2 {
                    match u32_at(p).and_then(|n| (p + 4).checked_add(n)) {
                        Some(next) if next <= end => p = next,
                        _ => return false,
                    }
                }
            }
            p == end && end <= body.len()
        };
        match opcode {
            op::SCHEMA => fields(2, 3).is_some(),
            op::CHANNEL => fields(4, 2).is_some_and(map_fits),
            // The summary's records (MCAP spec): fixed fields, then the length-prefixed ones.
            op::CHUNK_INDEX => fields(32, 1).and_then(|at| fields(at + 8, 1)).is_some(),
            op::ATTACHMENT_INDEX => fields(40, 2).is_some(),
            op::METADATA_INDEX => fields(16, 1).is_some(),
            op::STATISTICS => fields(42, 1).is_some(),
            // Compressed records are checked once decompressed (`chunk_records`).
            op::CHUNK => fields(28, 1).is_some_and(|at| {
                at > 32 || Self::records_fit(body.get(at + 8..).unwrap_or_default())
            }),
            _ => true,
        }
    }

    /// The summary section's records (between the data and the footer), each within the section,
    /// of a kind a summary holds, and each [`Walker::lengths_fit`]: checked before the mcap
    /// crate's summary reader parses them (a channel record there whose topic length said
    /// 2.6 GB was allocated as said; found by fuzzing).
    pub(crate) fn summary_fits(data: &[u8]) -> bool {
        Self::each_record_fits(data, |opcode| {
            matches!(
                opcode,
                op::SCHEMA
                    | op::CHANNEL
                    | op::CHUNK_INDEX
                    | op::ATTACHMENT_INDEX
                    | op::METADATA_INDEX
                    | op::STATISTICS
                    | op::SUMMARY_OFFSET
            )
        })
    }

    /// An uncompressed chunk's records, each within the data and each [`Walker::lengths_fit`].
    /// A chunk holds schemas, channels and messages only (the MCAP spec); any other record there
    /// would be parsed, and allocated, by the mcap crate unchecked.
    fn records_fit(data: &[u8]) -> bool {
        Self::each_record_fits(data, |opcode| {
            matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE)
        })
    }

    /// Every record of `data` lies within it, is of a kind `allowed` names, and
    /// [`Walker::lengths_fit`].
    fn each_record_fits(mut data: &[u8], allowed: impl Fn(u8) -> bool) -> bool {
        while !data.is_empty() {
            let Some(head) = data.get(..9) else {
                return false;
            };
            let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
            let Some(body) = usize::try_from(len).ok().and_then(|l| data.get(9..9 + l)) else {
                return false;
            };
            if !allowed(head[0]) || !Self::lengths_fit(head[0], body) {
                return false;
            }
            data = &data[9 + body.len()..];
        }
        true
    }

    /// A chunk record's records, all or none: a chunk whose CRC, compression or any record
    /// fails is damage as a whole.
    fn chunk_records(body: &[u8]) -> Result<(String, Vec<Record<'static>>), String> {
        if !Self::lengths_fit(op::CHUNK, body) {
            return Err("a length inside the chunk runs past its end".into());
        }
        let Record::Chunk { header, data } =
            mcap::parse_record(op::CHUNK, body).map_err(|e| format!("chunk header: {e}"))?
        else {
            return Err("not a chunk".into());
        };
        let compression = header.compression.clone();
        let (header, data) = match compression.as_str() {
            "" => (header, data),
            kind => {
                let plain = Self::decompress(kind, &data, header.uncompressed_size)?;
                if !Self::records_fit(&plain) {
                    return Err(format!(
                        "a length inside the {kind} chunk runs past its end once decompressed"
                    ));
                }
                // Handed on as the uncompressed chunk it is (its CRC is still checked).
                let header = mcap::records::ChunkHeader {
                    compression: String::new(),
                    compressed_size: plain.len() as u64,
                    ..header
                };
                (header, std::borrow::Cow::Owned(plain))
            }
        };
        let records = mcap::read::ChunkReader::new(header, &data)
            .map_err(|e| e.to_string())?
            .map(|r| r.map(Record::into_owned).map_err(|e| e.to_string()))
            .collect::<Result<Vec<_>, _>>()?;
        Ok((compression, records))
    }

    /// A compressed chunk's records, decompressed here rather than by the mcap crate, which
    /// allocates whatever size the chunk header states before it decompresses and parses the
    /// records unchecked. At most [`MAX_RECORD`] bytes, and exactly the size the header states.
    fn decompress(kind: &str, data: &[u8], stated: u64) -> Result<Vec<u8>, String> {
        use std::io::Read;
        if stated > MAX_RECORD {
            return Err(format!(
                "the chunk says it holds {stated} bytes uncompressed, over the {MAX_RECORD}-byte limit"
            ));
        }
        let reader: Box<dyn Read + '_> = match kind {
            "zstd" => Box::new(zstd::stream::read::Decoder::new(data).map_err(|e| e.to_string())?),
            "lz4" => Box::new(lz4::Decoder::new(data).map_err(|e| e.to_string())?),
            other => return Err(format!("unknown chunk compression {other:?}")),
        };
        let mut plain = Vec::new();
        reader
            .take(stated + 1)
            .read_to_end(&mut plain)
            .map_err(|e| format!("{kind}: {e}"))?;
        if plain.len() as u64 != stated {
            return Err(format!(
                "the {kind} chunk decompresses to {} bytes, its header says {stated}",
                plain.len()
            ));
        }
        Ok(plain)
    }

    /// Schemas and channels into the accumulator, messages linked to their channels.
    fn apply(
        &mut self,
        records: Vec<Record<'static>>,
    ) -> Result<Vec<mcap::Message<'static>>, String> {
        let mut messages = Vec::new();
        for record in records {
            match record {
                Record::Schema { header, data } => self
                    .channels
                    .add_schema(header, data)
                    .map_err(|e| e.to_string())?,
                Record::Channel(c) => self.channels.add_channel(c).map_err(|e| e.to_string())?,
                Record::Message { header, data } => {
                    let channel = self.channels.get(header.channel_id).ok_or_else(|| {
                        format!(
                            "a message on channel {}, which no readable record defines",
                            header.channel_id
                        )
                    })?;
                    messages.push(mcap::Message {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    });
                }
                Record::Unknown { opcode, .. } => {
                    return Err(format!("unknown record opcode {opcode:#04x}"))
                }
                _ => {}
            }
        }
        Ok(messages)
    }

    /// The next offset after `from` at which a whole chunk decodes, or `None`.
    fn resync(&self, from: u64) -> Option<u64> {
        const WINDOW: u64 = 1 << 20;
        let mut at = from;
        while at + RECORD_HEAD <= self.size {
            let len = WINDOW.min(self.size - at);
            let buf = self.read_at(at, len).ok()?;
            for (i, _) in buf.iter().enumerate().filter(|(_, &b)| b == op::CHUNK) {
                let cand = at + i as u64;
                if let Ok(Some((op::CHUNK, body))) = self.record_at(cand) {
                    if Self::chunk_records(&body).is_ok() {
                        return Some(cand);
                    }
                }
            }
            at += len;
        }
        None
    }

    /// Reads the next record and queues what it yields.
    fn step(&mut self) {
        let at = self.pos;
        if at >= self.size {
            self.end = Some(End::Clean { footer: false });
            return;
        }
        let record = self.record_at(at);
        let (opcode, body) = match record {
            Ok(Some(r)) => r,
            Ok(None) | Err(_) => {
                let reason = match record {
                    Err(e) => e,
                    _ => "the record runs past the end of the file".to_string(),
                };
                match self.resync(at + 1) {
                    Some(next) => {
                        self.pending.push_back(Item::Damaged(Damage {
                            start: at,
                            end: next,
                            reason,
                        }));
                        self.pos = next;
                    }
                    None => {
                        self.end = Some(End::Truncated { at, reason });
                    }
                }
                return;
            }
        };
        let next = at + RECORD_HEAD + body.len() as u64;
        let decoded = match opcode {
            op::DATA_END | op::FOOTER => {
                self.end = Some(End::Clean {
                    footer: opcode == op::FOOTER,
                });
                return;
            }
            op::CHUNK => {
                let records = Self::chunk_records(&body);
                let compression = records.as_ref().map_or(String::new(), |r| r.0.clone());
                self.pending.push_back(Item::Chunk {
                    offset: at,
                    compression,
                });
                records.map(|(_, records)| records)
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE if !Self::lengths_fit(opcode, &body) => {
                Err("a length inside the record runs past its end".into())
            }
            op::SCHEMA | op::CHANNEL | op::MESSAGE => mcap::parse_record(opcode, &body)
                .map(|r| vec![r.into_owned()])
                .map_err(|e| e.to_string()),
            // Indexes, statistics, attachments, metadata: not needed to read the messages.
            op::HEADER..=op::SUMMARY_OFFSET => Ok(Vec::new()),
            _ => Err(format!("unknown record opcode {opcode:#04x}")),
        };
        match decoded.and_then(|records| self.apply(records)) {
            Ok(messages) => self.pending.extend(messages.into_iter().map(Item::Message)),
            Err(reason) => {
                let what = if opcode == op::CHUNK {
                    "chunk".to_string()
                } else {
                    format!("record {opcode:#04x}")
                };
                self.pending.push_back(Item::Damaged(Damage {
                    start: at,
                    end: next,
                    reason: format!("{what} does not decode: {reason}"),
                }));
            }
        }
        self.pos = next;
    }
}

impl Iterator for Walker {
    type Item = Item;

    fn next(&mut self) -> Option<Item> {
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Some(item);
            }
            if self.end.is_some() {
                return None;
            }
            self.step();
        }
    }
}
