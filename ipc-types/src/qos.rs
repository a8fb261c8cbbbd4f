//! How much shared memory each pipeline service gets, by name.

use crate::names;

/// Shared-memory sizing of one pub/sub service. Every process opening the service uses these
/// numbers, so the creator and the openers agree.
///
/// Slots per publisher = `max_subscribers × (buffer + borrowed) + history + loaned`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    /// Subscriber buffer.
    pub buffer: usize,
    /// Samples a subscriber may hold at once.
    pub borrowed: usize,
    pub history: usize,
    /// Samples a publisher may loan at once.
    pub loaned: usize,
    /// Overwrite the oldest when a subscriber's buffer is full (frames, features); `false` for
    /// commands, which never drop.
    pub safe_overflow: bool,
}

impl Qos {
    pub fn slots_per_publisher(&self) -> usize {
        self.max_subscribers * (self.buffer + self.borrowed) + self.history + self.loaned
    }
}

/// Subscribers each service admits: its consumers, a recorder and one spare (profilers, tests).
pub const MAX_SUBSCRIBERS: usize = 4;
/// Publishers each service admits: the source and a replayer.
pub const MAX_PUBLISHERS: usize = 2;

/// The sizing of each pipeline service, by name; `None` for a name that is not ours.
pub fn qos(service: &str) -> Option<Qos> {
    let stream = Qos {
        max_publishers: MAX_PUBLISHERS,
        max_subscribers: MAX_SUBSCRIBERS,
        buffer: 1,
        borrowed: 1,
        history: 1,
        loaned: 1,
        safe_overflow: true,
    };
    Some(match service {
        // The executor holds the last few frames to match detections to their depth.
        names::CAMERA_FRAME => Qos {
            buffer: 2,
            borrowed: 4,
            ..stream
        },
        // History 1: a late (or restarted) subscriber gets the current query and Fs.
        names::SKETCH_QUERY | names::SKETCH_FEATURES => Qos {
            buffer: 2,
            ..stream
        },
        // The detector may hold one map while it waits for its query's Fs, and take the next.
        names::IMAGE_FEATURES => Qos {
            borrowed: 2,
            ..stream
        },
        names::GRASP_DETECTIONS => Qos {
            buffer: 4,
            ..stream
        },
        // Commands and outcomes never drop: a full buffer blocks the publisher briefly.
        names::GRASP_COMMAND | names::GRASP_OUTCOME => Qos {
            buffer: 16,
            safe_overflow: false,
            ..stream
        },
        _ => return None,
    })
}

/// Event-service sizing: every process of a service may hold a notifier and a listener.
pub const EVENT_MAX_NOTIFIERS: usize = MAX_PUBLISHERS + 2;
pub const EVENT_MAX_LISTENERS: usize = MAX_SUBSCRIBERS + 2;
