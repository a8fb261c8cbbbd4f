//! Camera frames reassembled from their four topics as a recording's messages go by. The
//! recorder's process tests include this file too (`#[path]`), so it uses nothing else here.

use std::collections::HashMap;

use sketchgrasp_recording::model::CameraFrame;
use sketchgrasp_recording::schemas::{
    decode_frame, FrameParts, TOPIC_CALIBRATION, TOPIC_COLOR, TOPIC_DEPTH, TOPIC_FRAME_HEADER,
};

/// The latest colour, depth and calibration parts seen.
#[derive(Default)]
pub struct FrameAssembler {
    parts: HashMap<String, Vec<u8>>,
}

impl FrameAssembler {
    /// Keeps an image part, or on a frame header decodes the frame its parts make (panicking if
    /// one is missing or the frame does not decode); `None` for a part or any other topic.
    pub fn push(&mut self, topic: &str, data: &[u8]) -> Option<CameraFrame> {
        match topic {
            TOPIC_COLOR | TOPIC_DEPTH | TOPIC_CALIBRATION => {
                self.parts.insert(topic.to_string(), data.to_vec());
                None
            }
            TOPIC_FRAME_HEADER => Some(
                decode_frame(&FrameParts {
                    color: &self.parts[TOPIC_COLOR],
                    depth: &self.parts[TOPIC_DEPTH],
                    calibration: &self.parts[TOPIC_CALIBRATION],
                    header: data,
                })
                .unwrap(),
            ),
            _ => None,
        }
    }
}
