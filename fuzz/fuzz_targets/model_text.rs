//! Fuzzes the five COLMAP text model readers (first byte picks the file kind).
#![no_main]
use gluemap_interop::model::text;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else { return };
    match which % 5 {
        0 => drop(text::cameras_from_bytes(bytes)),
        1 => drop(text::images_from_bytes(bytes)),
        2 => drop(text::points3d_from_bytes(bytes)),
        3 => drop(text::rigs_from_bytes(bytes)),
        _ => drop(text::frames_from_bytes(bytes)),
    }
});
