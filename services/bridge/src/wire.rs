//! One pipeline message on the link: the user header and the payload, as the sending host's
//! shared memory holds them, behind a small frame. Both hosts run the same build, so the
//! `repr(C)` layouts agree; everything else about a frame is checked before it is used, because
//! nothing from the network is trusted.
//!
//! ```text
//! magic "SGB1" | header_len u32 LE | payload_len u64 LE | header bytes | payload bytes
//! ```

use sketchgrasp_ipc_types::Header;

const MAGIC: [u8; 4] = *b"SGB1";
const PREAMBLE: usize = 4 + 4 + 8;

/// The largest payload a frame may declare: far above Fc at 1280×720 (about 7 MB), far below
/// what would hurt to allocate.
pub const MAX_PAYLOAD: usize = 64 << 20;

/// Why a frame from the link was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    #[error("frame of {0} bytes is shorter than its {PREAMBLE}-byte preamble")]
    Truncated(usize),
    #[error("frame does not start with the bridge's magic (SGB1): another program on this key?")]
    BadMagic,
    #[error("frame's header is {got} bytes, this build's Header is {want} (different builds on the two hosts?)")]
    HeaderSize { got: usize, want: usize },
    #[error("frame declares a {declared}-byte payload, {actual} bytes follow the header")]
    Length { declared: u64, actual: usize },
    #[error("payload of {len} bytes is not a whole number of {elem}-byte elements")]
    NotWhole { len: usize, elem: usize },
    #[error("payload of {len} bytes is larger than the {MAX_PAYLOAD}-byte limit")]
    TooLarge { len: usize },
}

fn header_bytes(header: &Header) -> &[u8] {
    // SAFETY: Header is repr(C) plain data (integers, floats, byte arrays); its bytes are read,
    // never reinterpreted as anything but bytes.
    unsafe {
        std::slice::from_raw_parts(
            (header as *const Header).cast::<u8>(),
            std::mem::size_of::<Header>(),
        )
    }
}

/// The frame for one message.
pub fn encode(header: &Header, payload: &[u8]) -> Vec<u8> {
    let h = header_bytes(header);
    let mut out = Vec::with_capacity(PREAMBLE + h.len() + payload.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(h);
    out.extend_from_slice(payload);
    out
}

/// The header and the payload bytes of a frame whose payload is a whole number of
/// `elem`-byte elements.
pub fn decode(frame: &[u8], elem: usize) -> Result<(Header, &[u8]), WireError> {
    if frame.len() < PREAMBLE {
        return Err(WireError::Truncated(frame.len()));
    }
    if frame[..4] != MAGIC {
        return Err(WireError::BadMagic);
    }
    let header_len = u32::from_le_bytes(frame[4..8].try_into().expect("4 bytes")) as usize;
    let payload_len = u64::from_le_bytes(frame[8..16].try_into().expect("8 bytes"));
    let want = std::mem::size_of::<Header>();
    if header_len != want {
        return Err(WireError::HeaderSize {
            got: header_len,
            want,
        });
    }
    let rest = &frame[PREAMBLE..];
    if rest.len() < want || (rest.len() - want) as u64 != payload_len {
        return Err(WireError::Length {
            declared: payload_len,
            actual: rest.len().saturating_sub(want),
        });
    }
    let payload = &rest[want..];
    if payload.len() > MAX_PAYLOAD {
        return Err(WireError::TooLarge { len: payload.len() });
    }
    if elem == 0 || !payload.len().is_multiple_of(elem) {
        return Err(WireError::NotWhole {
            len: payload.len(),
            elem,
        });
    }
    // SAFETY: exactly size_of::<Header>() bytes, read unaligned; every bit pattern is a valid
    // Header (integers, floats and byte arrays only; a category that is not UTF-8 reads as "").
    let header = unsafe { std::ptr::read_unaligned(rest.as_ptr().cast::<Header>()) };
    Ok((header, payload))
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

    #[test]
    fn a_frame_round_trips_header_and_payload() {
        let payload: Vec<u8> = (0..40u8).collect();
        let frame = encode(&header(), &payload);
        let (h, p) = decode(&frame, 4).unwrap();
        assert_eq!(h, header());
        assert_eq!(p, &payload[..]);
    }

    #[test]
    fn every_truncation_is_refused_by_name() {
        let frame = encode(&header(), &[1, 2, 3, 4, 5, 6, 7, 8]);
        for cut in 0..frame.len() {
            let err = decode(&frame[..cut], 4).unwrap_err();
            assert!(
                matches!(err, WireError::Truncated(_) | WireError::Length { .. }),
                "cut at {cut}: {err}"
            );
        }
    }

    #[test]
    fn bad_frames_are_refused() {
        let mut frame = encode(&header(), &[0; 8]);
        frame[0] = b'X';
        assert_eq!(decode(&frame, 4).unwrap_err(), WireError::BadMagic);

        let mut frame = encode(&header(), &[0; 8]);
        frame[4..8].copy_from_slice(&1u32.to_le_bytes());
        assert!(matches!(
            decode(&frame, 4).unwrap_err(),
            WireError::HeaderSize { got: 1, .. }
        ));

        let mut frame = encode(&header(), &[0; 8]);
        frame[8..16].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(matches!(
            decode(&frame, 4).unwrap_err(),
            WireError::Length {
                declared: u64::MAX,
                ..
            }
        ));

        let frame = encode(&header(), &[0; 6]);
        assert_eq!(
            decode(&frame, 4).unwrap_err(),
            WireError::NotWhole { len: 6, elem: 4 }
        );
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
