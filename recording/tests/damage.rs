//! Damage in the middle of a recording loses only what is damaged: a flipped byte in one
//! chunk, a chunk cut short, a bad chunk index. Every other chunk is served, the lost byte
//! range is named, and `info` says what was read.

use sketchgrasp_recording::reader::{Health, ReadOptions, Recording};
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

/// Runs the test `name` again in a child process whose address space is capped at 1 GiB (with
/// `SKETCHGRASP_CAPPED_CHILD` set, which the test checks to do its work), so an allocation of
/// what a garbled length says aborts the child and fails the test.
fn in_capped_child(name: &str) {
    let mut child = std::process::Command::new(std::env::current_exe().unwrap());
    child
        .args(["--exact", name, "--test-threads", "1"])
        .env("SKETCHGRASP_CAPPED_CHILD", "1");
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        use std::os::unix::process::CommandExt;
        child.pre_exec(|| {
            let cap = libc::rlimit {
                rlim_cur: 1 << 30,
                rlim_max: 1 << 30,
            };
            match libc::setrlimit(libc::RLIMIT_AS, &cap) {
                0 => Ok(()),
                _ => Err(std::io::Error::last_os_error()),
            }
        });
    }
    let out = child.output().unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn in_child() -> bool {
    std::env::var_os("SKETCHGRASP_CAPPED_CHILD").is_some()
}

/// Found by fuzzing (`fuzz/`, target `mcap_reader`).
#[test]
fn a_length_past_its_record_in_the_summary_is_damage_not_an_allocation() {
    // A 10-minute fuzz run: a channel record in the summary section whose topic length says
    // 2.6 GB, which the mcap crate's summary reader allocated.
    // The second: a channel record (in a chunk) whose metadata map holds a 4 GiB string; the
    // third: a map that ends after a key, so the parser read the value's length past it.
    if !in_child() {
        return in_capped_child(
            "a_length_past_its_record_in_the_summary_is_damage_not_an_allocation",
        );
    }
    for file in [
        "fuzz-oom-summary-channel.mcap",
        "fuzz-oom-channel-metadata.mcap",
        "fuzz-oom-channel-metadata-value.mcap",
    ] {
        let path = format!("{}/tests/{file}", env!("CARGO_MANIFEST_DIR"));
        // Their profiles are garbled too: opened as `info` opens foreign files.
        let rec = Recording::open_with(&path, ReadOptions { any_profile: true }).unwrap();
        let _ = rec.messages().map(|m| m.count());
    }
}

/// An MCAP file (no summary) of one chunk compressed with `compression`, holding `plain`, whose
/// header states `stated` uncompressed bytes; its CRC is right, so only the lengths are wrong.
fn one_compressed_chunk(
    plain: &[u8],
    compressed: &[u8],
    compression: &str,
    stated: u64,
) -> Vec<u8> {
    let record = |opcode: u8, body: &[u8]| {
        let mut r = vec![opcode];
        r.extend((body.len() as u64).to_le_bytes());
        r.extend(body);
        r
    };
    let string = |s: &str| {
        let mut b = (s.len() as u32).to_le_bytes().to_vec();
        b.extend(s.as_bytes());
        b
    };
    let mut chunk = Vec::new();
    chunk.extend([0u64.to_le_bytes(), 0u64.to_le_bytes(), stated.to_le_bytes()].concat());
    chunk.extend(crc32fast::hash(plain).to_le_bytes());
    chunk.extend(string(compression));
    chunk.extend((compressed.len() as u64).to_le_bytes());
    chunk.extend(compressed);
    let magic = b"\x89MCAP0\r\n";
    [
        magic.to_vec(),
        record(0x01, &[string("sketchgrasp"), string("test")].concat()),
        record(0x06, &chunk),
        record(0x0F, &0u32.to_le_bytes()),
        record(
            0x02,
            &[
                0u64.to_le_bytes().as_slice(),
                &0u64.to_le_bytes(),
                &0u32.to_le_bytes(),
            ]
            .concat(),
        ),
        magic.to_vec(),
    ]
    .concat()
}

/// The records of a compressed chunk are checked once decompressed, and its stated size is
/// bounded: the mcap crate would allocate a 4 GiB schema name found inside a zstd chunk, and the
/// 4 GiB a chunk header states, before reading either.
#[test]
fn a_length_past_its_record_in_a_compressed_chunk_is_damage_not_an_allocation() {
    if !in_child() {
        return in_capped_child(
            "a_length_past_its_record_in_a_compressed_chunk_is_damage_not_an_allocation",
        );
    }
    // A schema record: id, then a name whose length says 4 GiB inside a 46-byte record.
    let mut schema = 1u16.to_le_bytes().to_vec();
    schema.extend(0xFFFF_FFF0u32.to_le_bytes());
    schema.extend([b'x'; 40]);
    let mut plain = vec![0x03];
    plain.extend((schema.len() as u64).to_le_bytes());
    plain.extend(&schema);
    let zstd = zstd::bulk::compress(&plain, 3).unwrap();
    let mut lz4 = lz4::EncoderBuilder::new().build(Vec::new()).unwrap();
    std::io::Write::write_all(&mut lz4, &plain).unwrap();
    let lz4 = lz4.finish().0;
    let dir = tempfile::tempdir().unwrap();
    for (name, file) in [
        (
            "zstd",
            one_compressed_chunk(&plain, &zstd, "zstd", plain.len() as u64),
        ),
        (
            "lz4",
            one_compressed_chunk(&plain, &lz4, "lz4", plain.len() as u64),
        ),
        (
            "4 GiB stated",
            one_compressed_chunk(&plain, &zstd, "zstd", 1 << 32),
        ),
    ] {
        let path = dir.path().join("crafted.mcap");
        std::fs::write(&path, file).unwrap();
        let rec = Recording::open_with(&path, ReadOptions { any_profile: true }).unwrap();
        let _ = rec.messages().map(|m| m.count());
        let damage = rec.damaged();
        assert_eq!(damage.len(), 1, "{name}: {:?}", rec.health());
        eprintln!("{name}: {}", damage[0].reason);
    }
}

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
