//! File-level contract of recordings: round trip, determinism, splitting, and damaged input.

use sketchgrasp_recording::reader::{Health, ReadError, ReadOptions, Recording};
use sketchgrasp_recording::schemas::{self, *};
use sketchgrasp_recording::writer::{active_path, McapWriter, Split, WriteError, WriterOptions};

mod common;
use common::frames::FrameAssembler;
use common::*;

fn count(info: &sketchgrasp_recording::reader::Info, topic: &str) -> u64 {
    info.topics
        .iter()
        .find(|t| t.topic == topic)
        .map_or(0, |t| t.count)
}

#[test]
fn round_trip_with_summary_and_foxglove_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let files = write_run(&path, 10, WriterOptions::default());
    assert_eq!(files, vec![path.clone()]);
    assert!(!active_path(&path).exists());

    let rec = Recording::open(&path).unwrap();
    assert_eq!(rec.health(), &Health::Complete);
    let info = rec.info();
    assert_eq!(info.profile, PROFILE);
    assert_eq!(info.message_count, 1 + 10 * 6 + 1);
    assert_eq!(count(&info, TOPIC_COLOR), 10);
    assert_eq!(count(&info, TOPIC_ANNOTATIONS), 10);
    assert_eq!(count(&info, TOPIC_SKETCH_QUERY), 1);
    assert_eq!(info.compression, vec!["zstd".to_string()]);
    assert!(info.chunk_count.unwrap() >= 1);
    assert_eq!(info.duration_ns(), 10 * FRAME_NS);
    let color = info.topics.iter().find(|t| t.topic == TOPIC_COLOR).unwrap();
    assert_eq!(
        (color.schema_name.as_str(), color.schema_encoding.as_str()),
        ("foxglove.RawImage", "protobuf")
    );
    let text = info.to_string();
    assert!(
        text.contains("foxglove.ImageAnnotations") && text.contains("complete"),
        "{text}"
    );

    // Values come back exactly.
    let mut frames = 0;
    let mut assembler = FrameAssembler::default();
    for m in rec.messages().unwrap() {
        let m = m.unwrap();
        if let Some(f) = assembler.push(&m.channel.topic, &m.data) {
            assert_eq!(f, frame(frames));
            frames += 1;
            continue;
        }
        match m.channel.topic.as_str() {
            TOPIC_SKETCH_QUERY => assert_eq!(decode_query(&m.data).unwrap(), query()),
            TOPIC_DETECTIONS => {
                let d = decode_detections(&m.data).unwrap();
                assert_eq!(d, detections(d.header.seq));
            }
            _ => {}
        }
    }
    assert_eq!(frames, 10);
}

#[test]
fn same_messages_give_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_run(&a, 6, WriterOptions::default());
    write_run(&b, 6, WriterOptions::default());
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn time_going_backwards_is_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
    let q = encode_query(&query());
    w.write(&q, 2_000, 2_000).unwrap();
    w.write(&q, 2_000, 2_000).unwrap();
    let err = w.write(&q, 1_999, 1_999).unwrap_err();
    assert!(
        matches!(
            err,
            WriteError::TimeWentBackwards {
                previous: 2_000,
                got: 1_999,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains(TOPIC_SKETCH_QUERY));
    // The writer stays usable and the file complete.
    w.write(&q, 3_000, 3_000).unwrap();
    w.finish().unwrap();
    assert_eq!(Recording::open(&path).unwrap().info().message_count, 3);
}

#[test]
fn writes_to_active_then_renames() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.mcap");
    let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
    w.write(&encode_query(&query()), 1, 1).unwrap();
    assert!(active_path(&path).exists() && !path.exists());
    w.finish().unwrap();
    assert!(!active_path(&path).exists() && path.exists());
}

#[test]
fn bad_writer_options_are_refused() {
    let err = McapWriter::create("x.bag", WriterOptions::default())
        .err()
        .unwrap();
    assert!(err.to_string().contains("must end in .mcap"), "{err}");
    let opts = WriterOptions {
        split: Some(Split::Bytes(0)),
        ..Default::default()
    };
    assert!(McapWriter::create("x.mcap", opts).is_err());
}

#[test]
fn schema_conflict_on_a_topic_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = McapWriter::create(dir.path().join("c.mcap"), WriterOptions::default()).unwrap();
    let mut q = encode_query(&query());
    w.write(&q, 1, 1).unwrap();
    q.schema = SchemaKind::Detections;
    let err = w.write(&q, 2, 2).unwrap_err();
    assert!(
        err.to_string().contains("sketchgrasp.SketchQuery")
            && err.to_string().contains("sketchgrasp.Detections"),
        "{err}"
    );
}

#[test]
fn split_by_size_and_by_duration() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.mcap");
    let files = write_run(
        &path,
        40,
        WriterOptions {
            split: Some(Split::Bytes(100_000)),
            ..Default::default()
        },
    );
    assert!(files.len() >= 3, "{files:?}");
    assert_eq!(files[0], dir.path().join("s_0000.mcap"));
    let mut total = 0;
    for f in &files {
        let rec = Recording::open(f).unwrap();
        assert_eq!(rec.health(), &Health::Complete);
        total += rec.info().message_count;
        // A file closes at the first chunk boundary past the limit: a chunk of slack at most.
        assert!(rec.info().size_bytes < 100_000 + 60_000, "{}", rec.info());
    }
    assert_eq!(total, 1 + 40 * 6 + 1);

    let path = dir.path().join("d.mcap");
    let files = write_run(
        &path,
        40,
        WriterOptions {
            split: Some(Split::DurationNs(10 * FRAME_NS)),
            ..Default::default()
        },
    );
    assert_eq!(files.len(), 4, "{files:?}");
    for f in &files {
        let info = Recording::open(f).unwrap().info();
        assert!(info.duration_ns() < 10 * FRAME_NS, "{info}");
    }
}

#[test]
fn a_killed_recorder_leaves_a_file_without_summary_that_is_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let active = write_killed(&path, 5);
    let rec = Recording::open(&active).unwrap();
    assert_eq!(rec.health(), &Health::NoSummary);
    assert_eq!(rec.info().message_count, 20);
    assert_eq!(count(&rec.info(), TOPIC_DEPTH), 5);
    assert!(rec.info().to_string().contains("no summary"));
    assert_eq!(rec.messages().unwrap().filter(|m| m.is_ok()).count(), 20);
}

#[test]
fn a_truncated_file_reports_where_and_serves_the_readable_prefix() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    write_run(
        &path,
        30,
        WriterOptions {
            chunk_size: 32 * 1024,
            ..Default::default()
        },
    );
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();

    let rec = Recording::open(&cut).unwrap();
    assert!(
        matches!(rec.health(), Health::Truncated { .. }),
        "{:?}",
        rec.health()
    );
    let n = rec.info().message_count;
    assert!(n > 0 && n < 1 + 30 * 6 + 1, "recovered {n}");
    let items: Vec<_> = rec.messages().unwrap().collect();
    assert_eq!(items.iter().filter(|m| m.is_ok()).count() as u64, n);
    let last = items.last().unwrap().as_ref().unwrap_err();
    assert!(matches!(last, ReadError::Truncated { .. }));
    assert!(last.to_string().contains("truncated"), "{last}");
}

#[test]
fn other_profiles_and_non_mcap_files_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let ros = dir.path().join("ros.mcap");
    {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .create(std::io::BufWriter::new(
                std::fs::File::create(&ros).unwrap(),
            ))
            .unwrap();
        let s = w
            .add_schema("std_msgs/String", "ros2msg", b"string data")
            .unwrap();
        let c = w
            .add_channel(s, "/chatter", "cdr", &Default::default())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: c,
                sequence: 0,
                log_time: 1,
                publish_time: 1,
            },
            b"\0\x01\0\0",
        )
        .unwrap();
        w.finish().unwrap();
    }
    let err = Recording::open(&ros).err().unwrap();
    assert!(matches!(err, ReadError::WrongProfile { .. }));
    assert!(err.to_string().contains("\"ros2\""), "{err}");
    // `info` may still look inside.
    let rec = Recording::open_with(&ros, ReadOptions { any_profile: true }).unwrap();
    assert!(rec.info().to_string().contains("replay refuses it"));
    assert_eq!(rec.info().topics[0].topic, "/chatter");

    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "hello, not an mcap file").unwrap();
    let err = Recording::open(&text).err().unwrap();
    assert!(matches!(err, ReadError::NotMcap { .. }), "{err}");
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, "").unwrap();
    assert!(matches!(
        Recording::open(&empty).err().unwrap(),
        ReadError::NotMcap { .. }
    ));
    let magic_only = dir.path().join("magic.mcap");
    std::fs::write(&magic_only, mcap::MAGIC).unwrap();
    assert!(matches!(
        Recording::open(&magic_only).err().unwrap(),
        ReadError::NoHeader { .. }
    ));
    let missing = dir.path().join("missing.mcap");
    assert!(Recording::open(&missing)
        .err()
        .unwrap()
        .to_string()
        .contains("cannot open"));
    let _ = schemas::PROFILE;
}

/// The checked-in sample (`recordings/sample.mcap`, a demo run on the synthetic world recorded
/// with `sketchgrasp demo --record`; see `recordings/README.md`): frames, queries and detections.
#[test]
fn the_sample_recording_is_complete_and_replayable() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/sample.mcap");
    let rec = Recording::open(&path).unwrap();
    assert_eq!(rec.health(), &Health::Complete);
    let info = rec.info();
    assert!(info.size_bytes <= 10 * 1024 * 1024);
    assert_eq!(count(&info, TOPIC_COLOR), count(&info, TOPIC_FRAME_HEADER));
    assert!(count(&info, TOPIC_COLOR) > 0 && count(&info, TOPIC_SKETCH_QUERY) > 0);
    // One grasp overlay (foxglove.ImageAnnotations) per frame.
    assert_eq!(count(&info, TOPIC_ANNOTATIONS), count(&info, TOPIC_COLOR));
    assert_eq!(count(&info, TOPIC_DETECTIONS), count(&info, TOPIC_COLOR));
    let loaded = sketchgrasp_recording::replay::load(&rec, &Default::default()).unwrap();
    assert!(loaded.warning.is_none());
    let frames = loaded
        .items
        .iter()
        .filter(|t| matches!(t.item, sketchgrasp_recording::replay::Item::Frame(_)))
        .count() as u64;
    assert_eq!(frames, count(&info, TOPIC_COLOR));
}
