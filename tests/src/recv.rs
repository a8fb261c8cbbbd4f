//! Waiting on a channel with a deadline, keeping everything received. A module of the e2e
//! helpers that the launcher's own tests include too (`#[path]` in `launch/tests/common`), so it
//! uses only the standard library.

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// Receives from `rx`, appending each item to `seen`, until one satisfies `pred` (returned) or
/// `timeout` passes or the senders are gone (the error).
pub fn recv_until<T: Clone>(
    rx: &Receiver<T>,
    seen: &mut Vec<T>,
    timeout: Duration,
    mut pred: impl FnMut(&T) -> bool,
) -> Result<T, RecvTimeoutError> {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let item = rx.recv_timeout(left)?;
        seen.push(item.clone());
        if pred(&item) {
            return Ok(item);
        }
    }
}
