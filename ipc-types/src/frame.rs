//! The `camera/frame` payload: RGB8 rows then depth u16 in millimetres, split and checked.

/// Byte length of a `camera/frame` payload: RGB8 (`3·w·h`) then depth u16 (`2·w·h`).
pub fn frame_len(width: usize, height: usize) -> usize {
    width * height * 5
}

/// Byte offset of the depth plane in a `camera/frame` payload.
pub fn frame_depth_offset(width: usize, height: usize) -> usize {
    width * height * 3
}

/// A frame payload whose length does not match the header's size.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("frame payload has {len} bytes, a {width}×{height} frame needs {expected}")]
pub struct FrameSizeError {
    pub len: usize,
    pub width: usize,
    pub height: usize,
    pub expected: usize,
}

/// Splits a frame payload into RGB8 bytes and the depth plane in millimetres, in place.
pub fn split_frame(
    payload: &[u8],
    width: usize,
    height: usize,
) -> Result<(&[u8], &[u16]), FrameSizeError> {
    let expected = frame_len(width, height);
    if payload.len() != expected {
        return Err(FrameSizeError {
            len: payload.len(),
            width,
            height,
            expected,
        });
    }
    let (rgb, depth) = payload.split_at(frame_depth_offset(width, height));
    // SAFETY: u16 has no invalid bit patterns; `align_to` only yields the aligned middle.
    let (head, depth, tail) = unsafe { depth.align_to::<u16>() };
    if !head.is_empty() || !tail.is_empty() {
        // Only reachable for a payload not allocated by iceoryx2 at the service alignment.
        return Err(FrameSizeError {
            len: payload.len(),
            width,
            height,
            expected,
        });
    }
    Ok((rgb, depth))
}

/// Mutable form of [`split_frame`], for a camera writing into a loaned sample.
pub fn split_frame_mut(
    payload: &mut [u8],
    width: usize,
    height: usize,
) -> Result<(&mut [u8], &mut [u16]), FrameSizeError> {
    let expected = frame_len(width, height);
    let len = payload.len();
    if len != expected {
        return Err(FrameSizeError {
            len,
            width,
            height,
            expected,
        });
    }
    let (rgb, depth) = payload.split_at_mut(frame_depth_offset(width, height));
    // SAFETY: u16 has no invalid bit patterns; `align_to_mut` only yields the aligned middle.
    let (head, depth, tail) = unsafe { depth.align_to_mut::<u16>() };
    if !head.is_empty() || !tail.is_empty() {
        return Err(FrameSizeError {
            len,
            width,
            height,
            expected,
        });
    }
    Ok((rgb, depth))
}
