//! A `sketch/query` message from shared memory (untrusted): arbitrary bytes as a SketchQuery,
//! its strokes checked.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_ipc_types::SketchQuery;

fuzz_target!(|data: &[u8]| {
    let mut q = SketchQuery::default();
    let n = data.len().min(std::mem::size_of::<SketchQuery>());
    // SAFETY: SketchQuery is repr(C) of integers and f32s (every bit pattern is valid); at most
    // its size is copied into it.
    unsafe {
        std::ptr::copy_nonoverlapping(data.as_ptr(), &mut q as *mut SketchQuery as *mut u8, n);
    }
    if let Ok(strokes) = q.strokes() {
        let _ = SketchQuery::from_strokes(q.query_id, q.category, strokes);
    }
});
