//! What replay publishes, in order: camera frames (reassembled from their four topics) and sketch
//! queries, filtered by service and start offset. Publishing into iceoryx2 and pacing live in the
//! recorder crate (`sketchgrasp_recorder::replayer`), which stands in for the camera and the
//! sketch source.

use std::collections::HashMap;

use crate::model::{CameraFrame, SketchQuery};
use crate::reader::{ReadError, Recording};
use crate::schemas::{self, FrameParts, META_SERVICE};

/// Services replay can stand in for.
pub const REPLAYABLE: [&str; 2] = [schemas::SERVICE_CAMERA_FRAME, schemas::SERVICE_SKETCH_QUERY];

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Decode(#[from] schemas::DecodeError),
    #[error(
        "unknown topic {name:?}: replay republishes {}; this recording has {}",
        REPLAYABLE.join(", "),
        available.join(", ")
    )]
    UnknownTopic {
        name: String,
        available: Vec<String>,
    },
    #[error("the recording holds nothing to replay ({0})")]
    Empty(String),
}

#[derive(Clone, Debug, PartialEq)]
pub enum Item {
    Frame(CameraFrame),
    Query(SketchQuery),
}

/// One item with the log time it was recorded at.
#[derive(Clone, Debug, PartialEq)]
pub struct Timed {
    pub log_time: u64,
    pub item: Item,
}

#[derive(Clone, Debug, Default)]
pub struct Selection {
    /// Services to replay (`camera/frame`, `sketch/query`, with or without a leading `/`); empty
    /// means both.
    pub services: Vec<String>,
    /// Skip this many nanoseconds from the first message. The last query before the offset is
    /// still replayed first, so the pipeline has its sketch.
    pub start_offset_ns: u64,
}

/// Reads the items to replay; a damaged file yields what is readable and the warning.
pub struct Loaded {
    pub items: Vec<Timed>,
    pub warning: Option<String>,
}

/// Loads every item of the selection into memory (recordings for replay are small: the sample
/// is ≤ 10 MB; a streaming variant would pace straight from [`Recording::messages`]).
pub fn load(rec: &Recording, sel: &Selection) -> Result<Loaded, ReplayError> {
    let present: Vec<String> = {
        let mut v: Vec<String> = rec.topics().iter().map(|t| t.topic.clone()).collect();
        v.dedup();
        v
    };
    let mut want = Vec::new();
    for s in &sel.services {
        let bare = s.trim().trim_start_matches('/');
        match REPLAYABLE.iter().find(|r| **r == bare) {
            Some(r) => want.push(*r),
            None => {
                return Err(ReplayError::UnknownTopic {
                    name: s.clone(),
                    available: present,
                })
            }
        }
    }
    if want.is_empty() {
        want = REPLAYABLE.to_vec();
    }
    let mut items = Vec::new();
    let mut warning = None;
    let mut parts: HashMap<&'static str, Vec<u8>> = HashMap::new();
    let mut first: Option<u64> = None;
    let mut pending_query: Option<Timed> = None;
    for m in rec.messages()? {
        let m = match m {
            Ok(m) => m,
            Err(e @ ReadError::Truncated { .. }) => {
                warning = Some(e.to_string());
                break;
            }
            Err(e) => return Err(e.into()),
        };
        let t0 = *first.get_or_insert(m.log_time);
        let service = m.channel.metadata.get(META_SERVICE).map(String::as_str);
        if !service.is_some_and(|s| want.contains(&s)) {
            continue;
        }
        let before_start = m.log_time < t0.saturating_add(sel.start_offset_ns);
        let topic = m.channel.topic.as_str();
        let item = match topic {
            schemas::TOPIC_COLOR | schemas::TOPIC_DEPTH | schemas::TOPIC_CALIBRATION => {
                let key = match topic {
                    schemas::TOPIC_COLOR => schemas::TOPIC_COLOR,
                    schemas::TOPIC_DEPTH => schemas::TOPIC_DEPTH,
                    _ => schemas::TOPIC_CALIBRATION,
                };
                parts.insert(key, m.data.into_owned());
                continue;
            }
            schemas::TOPIC_FRAME_HEADER => {
                let (Some(c), Some(d), Some(k)) = (
                    parts.remove(schemas::TOPIC_COLOR),
                    parts.remove(schemas::TOPIC_DEPTH),
                    parts.remove(schemas::TOPIC_CALIBRATION),
                ) else {
                    // The parts were lost (a filtered or damaged file): skip the frame, say so.
                    warning.get_or_insert_with(|| {
                        "a camera frame header arrived without its images; that frame is skipped"
                            .to_string()
                    });
                    continue;
                };
                if before_start {
                    continue;
                }
                Item::Frame(schemas::decode_frame(&FrameParts {
                    color: &c,
                    depth: &d,
                    calibration: &k,
                    header: &m.data,
                })?)
            }
            schemas::TOPIC_SKETCH_QUERY => {
                let q = Timed {
                    log_time: m.log_time,
                    item: Item::Query(schemas::decode_query(&m.data)?),
                };
                if before_start {
                    pending_query = Some(q);
                    continue;
                }
                if let Some(p) = pending_query.take() {
                    items.push(p);
                }
                items.push(q);
                continue;
            }
            _ => continue,
        };
        if let Some(p) = pending_query.take() {
            items.push(p);
        }
        items.push(Timed {
            log_time: m.log_time,
            item,
        });
    }
    if let Some(p) = pending_query.take() {
        items.push(p);
    }
    if items.is_empty() {
        return Err(ReplayError::Empty(format!(
            "no {} after the start offset",
            want.join(" or ")
        )));
    }
    if !rec.damaged().is_empty() {
        let lost: Vec<String> = rec.damaged().iter().map(|d| d.to_string()).collect();
        let damaged = format!(
            "{} damaged range(s) skipped, the chunks around them kept: {}",
            lost.len(),
            lost.join("; ")
        );
        warning = Some(match warning {
            Some(w) => format!("{damaged}; {w}"),
            None => damaged,
        });
    }
    Ok(Loaded { items, warning })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Header;
    use crate::writer::{McapWriter, WriterOptions};

    fn query(id: u64) -> SketchQuery {
        SketchQuery {
            header: Header {
                query_id: id,
                ..Default::default()
            },
            strokes: vec![vec![[0.0, 0.0]]],
            word: None,
        }
    }

    fn frame(seq: u64) -> CameraFrame {
        let mut h = Header {
            seq,
            capture_time_unix_ns: 1_000 + seq,
            ..Default::default()
        };
        h.frame.width = 2;
        h.frame.height = 1;
        CameraFrame {
            header: h,
            rgb: vec![seq as u8; 6],
            depth_mm: vec![seq as u16; 2],
        }
    }

    #[test]
    fn frames_reassemble_and_the_start_offset_keeps_the_current_query() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mcap");
        let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
        w.write(&schemas::encode_query(&query(1)), 0, 0).unwrap();
        for seq in 0..5 {
            for p in schemas::encode_frame(&frame(seq)) {
                w.write(&p, 10 + seq * 100, 0).unwrap();
            }
        }
        w.finish().unwrap();
        let rec = Recording::open(&path).unwrap();

        let all = load(&rec, &Selection::default()).unwrap();
        assert_eq!(all.items.len(), 6);
        assert_eq!(all.items[0].item, Item::Query(query(1)));
        assert_eq!(all.items[3].item, Item::Frame(frame(2)));

        let later = load(
            &rec,
            &Selection {
                services: vec![],
                start_offset_ns: 250,
            },
        )
        .unwrap();
        // Frames 3 and 4 (at 310, 410), preceded by the query that was current.
        assert_eq!(later.items.len(), 3);
        assert_eq!(later.items[0].item, Item::Query(query(1)));
        assert_eq!(later.items[1].item, Item::Frame(frame(3)));

        let frames_only = load(
            &rec,
            &Selection {
                services: vec!["/camera/frame".into()],
                start_offset_ns: 0,
            },
        )
        .unwrap();
        assert!(frames_only
            .items
            .iter()
            .all(|t| matches!(t.item, Item::Frame(_))));

        let err = load(
            &rec,
            &Selection {
                services: vec!["grasp/detections".into()],
                start_offset_ns: 0,
            },
        )
        .err()
        .unwrap();
        assert!(
            err.to_string()
                .contains("unknown topic \"grasp/detections\"")
                && err.to_string().contains("/camera/frame/color"),
            "{err}"
        );
        let err = load(
            &rec,
            &Selection {
                services: vec![],
                start_offset_ns: 10_000,
            },
        );
        // Past the end only the current query is left; that still replays.
        assert_eq!(err.unwrap().items.len(), 1);
    }
}
