//! Fuzzes the COLMAP database BLOB decoders with arbitrary bytes and arbitrary (rows, cols)
//! headers, as a corrupt or hostile database would present them.
#![no_main]
use gluemap_interop::database::blob;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 17 {
        return;
    }
    let which = data[0];
    let rows = i64::from_le_bytes(data[1..9].try_into().unwrap()) % 100_000;
    let cols = i64::from_le_bytes(data[9..17].try_into().unwrap()) % 300;
    let bytes = &data[17..];
    match which % 8 {
        0 => drop(blob::decode_keypoints_blob(bytes, rows, cols)),
        1 => drop(blob::decode_descriptors_blob(bytes, rows, cols, (cols % 6) as i32 - 1)),
        2 => drop(blob::decode_matches_blob(bytes, rows, cols)),
        3 => drop(blob::decode_camera_blob(bytes)),
        4 => drop(blob::decode_rigid3_blob(bytes)),
        5 => drop(blob::decode_matrix3_row_major(bytes, "F")),
        6 => {
            let half = bytes.len() / 2;
            drop(blob::decode_qvec_tvec(&bytes[..half], &bytes[half..]))
        }
        _ => drop(blob::decode_f64_vec(bytes, "params")),
    }
});
