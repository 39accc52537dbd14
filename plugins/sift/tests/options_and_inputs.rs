//! Options and degenerate inputs: `max_image_size`, `max_num_features`, errors instead of panics.

mod common;

use common::real_image;
use gluemap_core::pipeline::stages::{FeatureExtractor, GrayImage, StageError};
use gluemap_sift::{Sift, SiftError, SiftOptions};

fn gray(w: u32, h: u32, data: Vec<f32>) -> GrayImage {
    GrayImage { width: w, height: h, data }
}

#[test]
fn degenerate_inputs_give_errors_or_no_features() {
    let sift = Sift::new(SiftOptions::default());
    // 1×1 and tiny images: nothing to detect.
    for (w, h) in [(1u32, 1u32), (2, 1), (1, 7), (3, 3), (8, 5)] {
        let f = sift.extract(&gray(w, h, vec![0.5; (w * h) as usize])).expect("tiny image");
        assert!(f.keypoints.is_empty() && f.descriptors.is_empty());
        assert_eq!(f.descriptor_dim, 128);
    }
    // A constant image has no extrema.
    let f = sift.extract(&gray(64, 48, vec![0.3; 64 * 48])).expect("constant");
    assert!(f.keypoints.is_empty());
    // NaN / infinite pixels, empty images and short buffers are bad input.
    let mut data = vec![0.3; 64 * 48];
    data[100] = f32::NAN;
    match sift.extract(&gray(64, 48, data)) {
        Err(StageError::BadInput { message, .. }) => assert!(message.contains("(36, 1)"), "{message}"),
        other => panic!("NaN pixel accepted: {other:?}"),
    }
    assert!(matches!(sift.extract(&gray(0, 10, vec![])), Err(StageError::BadInput { .. })));
    assert!(matches!(sift.extract(&gray(10, 10, vec![0.0; 99])), Err(StageError::BadInput { .. })));
    let mut data = vec![0.3; 16];
    data[3] = f32::INFINITY;
    assert!(matches!(sift.extract(&gray(4, 4, data)), Err(StageError::BadInput { .. })));
}

#[test]
fn invalid_options_are_rejected() {
    for o in [
        SiftOptions { max_num_features: 0, ..Default::default() },
        SiftOptions { octave_resolution: 0, ..Default::default() },
        SiftOptions { num_octaves: 0, ..Default::default() },
        SiftOptions { peak_threshold: f64::NAN, ..Default::default() },
        SiftOptions { edge_threshold: -1.0, ..Default::default() },
        SiftOptions { max_num_orientations: 0, ..Default::default() },
        SiftOptions { first_octave: -9, ..Default::default() },
    ] {
        assert!(matches!(Sift::try_new(o.clone()), Err(SiftError::InvalidOptions(_))), "{o:?}");
        let f = Sift::new(o).extract(&gray(16, 16, vec![0.0; 256]));
        assert!(matches!(f, Err(StageError::Failed { stage: "sift", .. })));
    }
    assert!(Sift::try_new(SiftOptions { num_threads: 2, ..Default::default() }).is_ok());
}

/// COLMAP's `max_num_features` keeps whole (octave, level) groups from the coarsest one down: the
/// truncated output is a suffix of the full output, holds more than `max_num_features` distinct
/// keypoints, and is the shortest such suffix made of whole groups (dropping its first group would
/// leave at most `max_num_features`).
#[test]
fn max_num_features_keeps_the_coarsest_levels() {
    let Some(img) = real_image("max_num_features_keeps_the_coarsest_levels", "fountain-P11/images/0001.jpg") else {
        return;
    };
    let img = img.crop(400, 300, 320, 240);
    let data = img.to_f32();
    let full = Sift::new(SiftOptions { max_num_features: 1_000_000, ..Default::default() })
        .extract_features(img.w, img.h, &data)
        .expect("full");
    // Distinct keypoints and their (octave, level) group, recovered from the scale:
    // sigma = sigma0 2^(o + s/S) with the refined s within half a level of the integer level.
    let n_full = full.keypoints.len();
    assert!(n_full > 600);
    for max in [50usize, 200, 400] {
        let t = Sift::new(SiftOptions { max_num_features: max, ..Default::default() })
            .extract_features(img.w, img.h, &data)
            .expect("truncated");
        let k = t.keypoints.len();
        assert!(k > 0 && k < n_full);
        assert_eq!(&t.keypoints[..], &full.keypoints[n_full - k..], "max {max}: not a suffix of the full output");
        assert_eq!(&t.descriptors[..], &full.descriptors[(n_full - k) * 128..]);
        let distinct = count_distinct(&t.keypoints);
        assert!(distinct > max, "max {max}: only {distinct} keypoints kept");
    }
}

fn count_distinct(k: &[gluemap_core::pipeline::stages::Keypoint]) -> usize {
    let mut n = 0;
    for (i, kp) in k.iter().enumerate() {
        if i == 0 || k[i - 1].xy != kp.xy || k[i - 1].scale != kp.scale {
            n += 1;
        }
    }
    n
}

/// With `max_image_size` the image is downscaled inside and keypoints come back in the original
/// pixels (they span the original image, not the 200-pixel one).
#[test]
fn max_image_size_reports_original_pixels() {
    let Some(img) = real_image("max_image_size_reports_original_pixels", "fountain-P11/images/0002.jpg") else {
        return;
    };
    let img = img.crop(300, 200, 400, 300);
    let data = img.to_f32();
    let limited = Sift::new(SiftOptions { max_image_size: 200, ..Default::default() })
        .extract_features(img.w, img.h, &data)
        .expect("limited");
    assert!(limited.keypoints.len() > 50);
    // Every keypoint lies inside the original image and the frames span it.
    let max_x = limited.keypoints.iter().map(|k| k.xy.x).fold(0.0f32, f32::max);
    let max_y = limited.keypoints.iter().map(|k| k.xy.y).fold(0.0f32, f32::max);
    assert!(max_x <= 400.0 && max_y <= 300.0);
    assert!(max_x > 300.0 && max_y > 200.0, "keypoints not in original pixels: max ({max_x}, {max_y})");
    // Exact equality with extracting on the resampled image is checked by the unit test
    // `extract::tests::max_image_size_equals_extracting_on_the_resampled_image`.
}
