//! The dataset readers: VMRD grasps and annotations, Cornell rectangles, GraspNet .npy. The first
//! byte picks the reader.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sketchgrasp_world::{cornell, graspnet, vmrd};

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let text = String::from_utf8_lossy(rest);
    match which % 4 {
        0 => drop(vmrd::parse_grasps(&text, "fuzz.txt")),
        1 => drop(vmrd::parse_annotation(&text, "fuzz.xml")),
        2 => drop(cornell::parse_cornell(&text, "fuzzcpos.txt")),
        _ => drop(graspnet::parse_graspnet_npy(rest, "fuzz.npy")),
    }
});
