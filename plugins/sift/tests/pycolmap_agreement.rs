//! Agreement with the oracle, pycolmap 4.2.1's CPU SIFT, on crops of real images: exactly the same
//! number of features, in the same order (positions, scales, orientations to float precision), and
//! descriptor bytes that differ by at most 1 (plugins/sift/README.md states exactly this: measured
//! over 47 full images, 99.979 % of descriptors byte-identical, max difference 1; these crops are
//! byte-identical).

mod common;

use common::{frames, match_frames, pycolmap_sift, real_image, require_pycolmap};
use gluemap_sift::{Sift, SiftOptions};

fn check(test: &str, rel: &str, crop: Option<(usize, usize, usize, usize)>) {
    let Some(python) = require_pycolmap(test) else { return };
    let Some(full) = real_image(test, rel) else { return };
    let img = match crop {
        Some((x, y, w, h)) => full.crop(x, y, w, h),
        None => full,
    };
    let ours = Sift::new(SiftOptions::default()).extract_features(img.w, img.h, &img.to_f32()).expect("extract");
    let (ref_kp, ref_desc) = pycolmap_sift(&python, &img);
    let ours_kp = frames(&ours);
    let n = ours_kp.len() as f64;
    let m = ref_kp.len() as f64;
    eprintln!("{test}: ours {n} pycolmap {m}");
    assert!(m > 200.0, "{test}: the crop should carry a few hundred features, pycolmap finds {m}");
    assert_eq!(n, m, "{test}: {n} features vs pycolmap's {m}");
    let fwd = match_frames(&ours_kp, &ref_kp, 0.02, 1e-3, Some(2e-3));
    let back = match_frames(&ref_kp, &ours_kp, 0.02, 1e-3, Some(2e-3));
    let fwd_rate = fwd.iter().filter(|j| j.is_some()).count() as f64 / n;
    let back_rate = back.iter().filter(|j| j.is_some()).count() as f64 / m;
    eprintln!("{test}: matched {fwd_rate:.4} of ours, {back_rate:.4} of pycolmap's");
    assert!(fwd_rate == 1.0 && back_rate == 1.0, "{test}: frame agreement {fwd_rate} / {back_rate}");
    let out_of_order = fwd.iter().enumerate().filter(|(i, j)| **j != Some(*i)).count();
    assert_eq!(out_of_order, 0, "{test}: {out_of_order} features not at pycolmap's index");
    let mut max_diff = 0;
    let mut total_diff = 0u64;
    let mut pairs = 0u64;
    for (i, j) in fwd.iter().enumerate() {
        let Some(j) = *j else { continue };
        let a = &ours.descriptors[128 * i..128 * i + 128];
        let b = &ref_desc[128 * j..128 * j + 128];
        for (&u, &v) in a.iter().zip(b) {
            let d = (u as i32 - v as i32).unsigned_abs();
            max_diff = max_diff.max(d);
            total_diff += d as u64;
        }
        pairs += 1;
    }
    let mean = total_diff as f64 / (128 * pairs) as f64;
    eprintln!("{test}: descriptor bytes: mean |diff| {mean:.5}, max {max_diff}");
    assert!(mean < 1e-3 && max_diff <= 1, "{test}: descriptors differ (mean {mean}, max {max_diff})");
}

#[test]
fn fountain_crop_matches_pycolmap() {
    check("fountain_crop_matches_pycolmap", "fountain-P11/images/0005.jpg", Some((500, 300, 480, 360)));
}

#[test]
fn temple_matches_pycolmap() {
    check("temple_matches_pycolmap", "templeSparseRing/images/templeSR0001.png", None);
}
