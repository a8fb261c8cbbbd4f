//! Damage in the middle of a recording loses only what is damaged: a flipped byte in one
//! chunk, a chunk cut short, a bad chunk index. Every other chunk is served, the lost byte
//! range is named, and `info` says what was read.

use sketchgrasp_recording::reader::{Health, Recording};
use sketchgrasp_recording::writer::WriterOptions;

mod common;
use common::*;

const FRAMES: u64 = 30;
/// Query, 6 messages per frame, one log line.
const MESSAGES: u64 = 1 + FRAMES * 6 + 1;

/// A recording of several chunks and its chunk indexes (offset, record length), sorted.
fn recording(dir: &std::path::Path) -> (Vec<u8>, Vec<(u64, u64)>) {
    let path = dir.join("full.mcap");
    write_run(
        &path,
        FRAMES,
        WriterOptions {
            chunk_size: 32 * 1024,
            ..Default::default()
        },
    );
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut chunks: Vec<(u64, u64)> = summary
        .chunk_indexes
        .iter()
        .map(|c| (c.chunk_start_offset, c.chunk_length))
        .collect();
    chunks.sort_unstable();
    assert!(chunks.len() >= 5, "{} chunks", chunks.len());
    (bytes, chunks)
}

fn messages(rec: &Recording) -> Vec<u64> {
    rec.messages()
        .unwrap()
        .map(|m| m.expect("no error item on a file with a footer").log_time)
        .collect()
}

#[test]
fn a_flipped_byte_loses_its_chunk_and_nothing_else() {
    let dir = tempfile::tempdir().unwrap();
    let (mut bytes, chunks) = recording(dir.path());
    let (start, len) = chunks[chunks.len() / 2];
    bytes[(start + len / 2) as usize] ^= 0x40;
    let path = dir.path().join("flipped.mcap");
    std::fs::write(&path, &bytes).unwrap();

    let rec = Recording::open(&path).unwrap();
    assert_eq!(rec.damaged().len(), 1, "{:?}", rec.damaged());
    let d = &rec.damaged()[0];
    assert_eq!((d.start, d.end), (start, start + len), "{d}");
    let read = messages(&rec);
    assert!(read.len() as u64 > MESSAGES / 2 && (read.len() as u64) < MESSAGES);
    // The chunks after the damaged one are read: the last frame and the closing log line.
    assert_eq!(*read.last().unwrap(), T0 + FRAMES * FRAME_NS);
    let info = rec.info();
    assert_eq!(info.message_count, read.len() as u64);
    let text = info.to_string();
    assert!(
        text.contains("state:       damaged") && text.contains(&format!("bytes {start}..")),
        "{text}"
    );
}

#[test]
fn a_chunk_cut_short_loses_at_most_its_neighbour_and_the_rest_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let (bytes, chunks) = recording(dir.path());
    let (start, len) = chunks[1];
    let cut_at = (start + len / 2) as usize;
    let mut spliced = bytes[..cut_at].to_vec();
    spliced.extend_from_slice(&bytes[cut_at + 1000..]);
    let path = dir.path().join("cut.mcap");
    std::fs::write(&path, &spliced).unwrap();

    let rec = Recording::open(&path).unwrap();
    assert!(!rec.damaged().is_empty());
    assert_eq!(rec.damaged()[0].start, start, "{:?}", rec.damaged());
    // The offsets in the summary no longer match the data: said so, and not trusted.
    assert!(
        matches!(rec.health(), Health::SummaryDamaged { .. }),
        "{:?}",
        rec.health()
    );
    let read = messages(&rec);
    assert!(read.len() as u64 > MESSAGES / 2, "read {}", read.len());
    assert_eq!(*read.last().unwrap(), T0 + FRAMES * FRAME_NS);
    assert_eq!(rec.info().message_count, read.len() as u64);
}

#[test]
fn a_bad_chunk_index_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (mut bytes, chunks) = recording(dir.path());
    // The first chunk index record names the first chunk's offset: point it elsewhere.
    let first = chunks[0].0.to_le_bytes();
    let summary_start = chunks.last().map(|(s, l)| s + l).unwrap() as usize;
    let at = bytes[summary_start..]
        .windows(8)
        .position(|w| w == first)
        .expect("the index holds the offset")
        + summary_start;
    bytes[at] ^= 0x01;
    let path = dir.path().join("index.mcap");
    std::fs::write(&path, &bytes).unwrap();

    let rec = Recording::open(&path).unwrap();
    assert!(
        matches!(rec.health(), Health::SummaryDamaged { .. }),
        "{:?}",
        rec.health()
    );
    assert!(rec.damaged().is_empty());
    assert_eq!(messages(&rec).len() as u64, MESSAGES);
    let info = rec.info();
    assert_eq!(info.message_count, MESSAGES);
    assert!(info.to_string().contains("summary damaged"), "{info}");
}

#[test]
fn the_shipped_sample_with_a_flipped_byte_keeps_its_other_chunks() {
    let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/../recordings/sample.mcap");
    let mut bytes = std::fs::read(sample).unwrap();
    let total = Recording::open(sample).unwrap().info().message_count;
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sample.mcap");
    std::fs::write(&path, &bytes).unwrap();
    let rec = Recording::open(&path).unwrap();
    let read = messages(&rec).len() as u64;
    let d = &rec.damaged()[0];
    assert!(d.start <= mid as u64 && (mid as u64) < d.end, "{d}");
    // One chunk lost, not the rest of the file.
    assert!(read < total && read > total / 2, "{read} of {total}");
}

/// Found by fuzzing (`fuzz/`, target `mcap_reader`): a schema record whose string length says
/// 4 GiB in a 50-byte record made the parser allocate it (an abort on memory).
#[test]
fn a_length_past_its_record_is_damage_not_an_allocation() {
    // The second: an attachment record with a garbled name length inside an uncompressed chunk.
    for file in [
        "fuzz-oom-string-length.mcap",
        "fuzz-oom-record-in-chunk.mcap",
    ] {
        let path = format!("{}/tests/{file}", env!("CARGO_MANIFEST_DIR"));
        let rec = Recording::open(&path).unwrap();
        assert!(!rec.damaged().is_empty(), "{file}: {:?}", rec.health());
        let _ = rec.messages().unwrap().count();
    }
}
