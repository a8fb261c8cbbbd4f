//! The offset between two hosts' CLOCK_MONOTONIC, from repeated ping-pongs over the link.
//!
//! A ping leaves at our `t0`, the peer stamps `tp` with its clock, the pong is back at our `t1`.
//! Whatever the two one-way delays, the peer's clock at `tp` read ours somewhere in `[t0, t1]`,
//! so `offset = tp − (t0 + t1) / 2` is off by at most `(t1 − t0) / 2`. Of the recent pings the
//! one with the shortest round trip gives the tightest bound: that is the estimate.

use std::collections::VecDeque;

use sketchgrasp_ipc_types::Header;

/// Round trips kept; at the bridge's 10 pings a second, the last 6.4 s.
pub const WINDOW: usize = 64;

/// One completed ping-pong, nanoseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RoundTrip {
    /// Ours, when the ping left.
    pub t0: u64,
    /// The peer's, when it answered.
    pub peer: u64,
    /// Ours, when the pong came back.
    pub t1: u64,
}

/// The peer's clock minus ours, and how far off it may be.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Offset {
    pub offset_ns: i64,
    /// Half the round trip it came from: the true offset is within ± this.
    pub uncertainty_ns: u64,
    /// Round trips it was chosen from.
    pub samples: usize,
}

impl RoundTrip {
    fn offset(&self) -> Offset {
        let mid = (i128::from(self.t0) + i128::from(self.t1)) / 2;
        Offset {
            offset_ns: (i128::from(self.peer) - mid) as i64,
            uncertainty_ns: self.t1.saturating_sub(self.t0) / 2,
            samples: 1,
        }
    }
}

/// The recent round trips to one peer.
#[derive(Debug, Default)]
pub struct Estimator {
    recent: VecDeque<RoundTrip>,
}

impl Estimator {
    /// Adds a round trip; one that ends before it starts is ignored.
    pub fn add(&mut self, rt: RoundTrip) {
        if rt.t1 < rt.t0 {
            return;
        }
        if self.recent.len() == WINDOW {
            self.recent.pop_front();
        }
        self.recent.push_back(rt);
    }

    /// The estimate from the shortest recent round trip (the earliest of equals).
    pub fn offset(&self) -> Option<Offset> {
        let best = self.recent.iter().min_by_key(|rt| rt.t1 - rt.t0)?;
        Some(Offset {
            samples: self.recent.len(),
            ..best.offset()
        })
    }
}

/// Moves every stage stamp of a header from the sender's clock to this host's: `offset_ns` is
/// the sender's clock minus ours. Unset stamps (0) stay unset; a stamp that would fall before
/// our clock's start is clamped to 1 ns (still set).
pub fn to_local_clock(header: &mut Header, offset_ns: i64) {
    for stamp in &mut header.stamps {
        for t in [
            &mut stamp.received_ns,
            &mut stamp.computed_ns,
            &mut stamp.published_ns,
        ] {
            if *t != 0 {
                let local = i128::from(*t) - i128::from(offset_ns);
                *t = local.clamp(1, i128::from(u64::MAX)) as u64;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sketchgrasp_ipc_types::{Category, Stage};

    fn header() -> Header {
        let mut h = Header {
            seq: 7,
            query_id: 3,
            category: Category::new("banana").unwrap(),
            ..Header::default()
        };
        h.stamp_mut(Stage::Camera).published_ns = 1_000;
        h.stamp_mut(Stage::ImageEncoder).received_ns = 2_000;
        h.frame.width = 320;
        h
    }

    /// A peer whose clock runs `offset` ahead of ours, reached with these one-way delays.
    fn trip(t0: u64, offset: i64, out: u64, back: u64) -> RoundTrip {
        let at_peer = t0 + out;
        RoundTrip {
            t0,
            peer: (at_peer as i64 + offset) as u64,
            t1: at_peer + back,
        }
    }

    #[test]
    fn the_true_offset_lies_within_the_stated_uncertainty() {
        let mut e = Estimator::default();
        let offset = -3_000_000_123i64;
        // Asymmetric, varying delays: 50-900 µs out, 20-700 µs back.
        for i in 0..40u64 {
            let out = 50_000 + (i * 7919) % 850_000;
            let back = 20_000 + (i * 104_729) % 680_000;
            e.add(trip(10_000_000_000 + i * 100_000_000, offset, out, back));
        }
        let est = e.offset().unwrap();
        assert!(
            (est.offset_ns - offset).unsigned_abs() <= est.uncertainty_ns,
            "{est:?}"
        );
        assert_eq!(est.samples, 40);
    }

    #[test]
    fn the_estimate_is_the_shortest_round_trip_of_the_window() {
        // Naive reference: every round trip's bound, the narrowest one kept.
        let trips: Vec<RoundTrip> = (0..100u64)
            .map(|i| {
                trip(
                    1_000_000 + i * 1000,
                    5_000,
                    10 + (i * 37) % 91,
                    10 + (i * 53) % 89,
                )
            })
            .collect();
        let mut e = Estimator::default();
        for t in &trips {
            e.add(*t);
        }
        let window = &trips[trips.len() - WINDOW..];
        let mut naive: Option<(u64, i64)> = None;
        for t in window {
            let rtt = t.t1 - t.t0;
            let off = t.peer as i64 - ((t.t0 + t.t1) / 2) as i64;
            if naive.is_none_or(|(best, _)| rtt < best) {
                naive = Some((rtt, off));
            }
        }
        let (rtt, off) = naive.unwrap();
        let est = e.offset().unwrap();
        assert_eq!((est.offset_ns, est.uncertainty_ns), (off, rtt / 2));
        assert_eq!(est.samples, WINDOW);
    }

    #[test]
    fn nothing_measured_is_no_estimate_and_a_backwards_trip_is_ignored() {
        let mut e = Estimator::default();
        assert_eq!(e.offset(), None);
        e.add(RoundTrip {
            t0: 10,
            peer: 5,
            t1: 9,
        });
        assert_eq!(e.offset(), None);
    }

    #[test]
    fn stamps_move_to_the_local_clock_and_unset_ones_stay_unset() {
        let mut h = header();
        to_local_clock(&mut h, 400);
        assert_eq!(h.stamp(Stage::Camera).published_ns, 600);
        assert_eq!(h.stamp(Stage::ImageEncoder).received_ns, 1_600);
        assert_eq!(h.stamp(Stage::Camera).received_ns, 0);
        to_local_clock(&mut h, -400);
        assert_eq!(h, header());
        to_local_clock(&mut h, 5_000);
        assert_eq!(h.stamp(Stage::Camera).published_ns, 1);
    }
}
