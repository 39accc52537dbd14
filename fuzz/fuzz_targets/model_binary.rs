//! Fuzzes the five COLMAP binary model readers: the first byte picks the file kind, the rest is
//! the file's contents. Any input must give Ok or Err — never a panic, an abort or a huge allocation.
#![no_main]
use gluemap_interop::model::binary;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else { return };
    match which % 5 {
        0 => drop(binary::cameras_from_bytes(bytes)),
        1 => drop(binary::images_from_bytes(bytes)),
        2 => drop(binary::points3d_from_bytes(bytes)),
        3 => drop(binary::rigs_from_bytes(bytes)),
        _ => drop(binary::frames_from_bytes(bytes)),
    }
});
