//! Geometric behaviour on real and synthetic images: repeatability under an exact 90° rotation and
//! a 2× downscaling of a real image, and the position/scale of a synthetic Gaussian blob.

mod common;

use common::{frames, match_frames, real_image, Grey};
use gluemap_sift::{Sift, SiftOptions};

fn features(img: &Grey) -> Vec<[f32; 4]> {
    frames(&Sift::new(SiftOptions::default()).extract_features(img.w, img.h, &img.to_f32()).expect("extract"))
}

/// Distinct keypoint frames (one entry per position/scale, orientations dropped).
fn distinct(f: &[[f32; 4]]) -> Vec<[f32; 4]> {
    let mut out: Vec<[f32; 4]> = Vec::new();
    for k in f {
        if out.last().is_none_or(|l| l[0] != k[0] || l[1] != k[1] || l[2] != k[2]) {
            out.push([k[0], k[1], k[2], 0.0]);
        }
    }
    out
}

fn test_crop(test: &str) -> Option<Grey> {
    real_image(test, "fountain-P11/images/0003.jpg").map(|g| g.crop(600, 350, 320, 240))
}

/// Rotating the pixel grid by 90° clockwise maps COLMAP coordinates (X, Y) of a w×h image to
/// (h - Y, X). VLFeat's pipeline is not exactly rotation-symmetric (the 2× upsampling replicates
/// the last row/column and the extremum scan/refinement visit pixels in raster order), so a small
/// fraction of keypoints near the decision thresholds changes; measured: 0.923 of 723 keypoints
/// re-detected within 0.1 px and 1 % scale on this crop (threshold 0.85).
#[test]
fn keypoints_follow_an_exact_90_degree_rotation() {
    let Some(img) = test_crop("keypoints_follow_an_exact_90_degree_rotation") else { return };
    let (w, h) = (img.w, img.h);
    // rotated(x', y') = img(y', h-1-x'), size h × w.
    let mut rot = Grey { w: h, h: w, data: vec![0; w * h] };
    for yr in 0..w {
        for xr in 0..h {
            rot.data[yr * h + xr] = img.data[(h - 1 - xr) * w + yr];
        }
    }
    let a: Vec<[f32; 4]> = distinct(&features(&img)).iter().map(|k| [h as f32 - k[1], k[0], k[2], 0.0]).collect();
    let b = distinct(&features(&rot));
    let rate = match_frames(&a, &b, 0.1, 0.01, None).iter().filter(|m| m.is_some()).count() as f64 / a.len() as f64;
    eprintln!("rotation: {} keypoints, re-detected {rate:.3}", a.len());
    assert!(a.len() > 300);
    assert!(rate > 0.85, "only {rate} of the keypoints re-detected after a 90° rotation");
}

/// Halving the image (2×2 box average) maps (X, Y, σ) to (X/2, Y/2, σ/2). The box filter and the
/// sampling change the image content at the finest scales (the σ ≈ 1 keypoints of the doubled
/// octave have no counterpart), so only keypoints with σ ≥ 3 in the original are expected back:
/// measured 0.931 of 87 within 1 px (half-image pixels) and 15 % scale (threshold 0.8).
#[test]
fn keypoints_follow_a_2x_downscaling() {
    let Some(img) = test_crop("keypoints_follow_a_2x_downscaling") else { return };
    let (w2, h2) = (img.w / 2, img.h / 2);
    let mut half = Grey { w: w2, h: h2, data: vec![0; w2 * h2] };
    for y in 0..h2 {
        for x in 0..w2 {
            let s: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .iter()
                .map(|(dx, dy)| img.data[(2 * y + dy) * img.w + 2 * x + dx] as u32)
                .sum();
            half.data[y * w2 + x] = ((s + 2) / 4) as u8;
        }
    }
    let a: Vec<[f32; 4]> = distinct(&features(&img))
        .iter()
        .filter(|k| k[2] >= 3.0)
        .map(|k| [k[0] / 2.0, k[1] / 2.0, k[2] / 2.0, 0.0])
        .collect();
    let b = distinct(&features(&half));
    let rate = match_frames(&a, &b, 1.0, 0.15, None).iter().filter(|m| m.is_some()).count() as f64 / a.len() as f64;
    eprintln!("downscaling: {} keypoints with sigma >= 3, re-detected {rate:.3}", a.len());
    assert!(a.len() > 50);
    assert!(rate > 0.8, "only {rate} of the coarse keypoints re-detected after halving the image");
}

/// A bright isotropic Gaussian blob of standard deviation s on a dark background: the DoG extremum
/// lies at its centre. The scale-normalised Laplacian of the blob peaks at σ = s (Lindeberg 1998);
/// the DoG `G(kσ) - G(σ)` approximates the Laplacian at the geometric mean `√k σ` while VLFeat labels
/// it with the lower scale σ, so the reported scale is `s / √k = 2^{-1/(2S)} s ≈ 0.891 s` for S = 3.
#[test]
fn gaussian_blob_gives_its_centre_and_scale() {
    let (w, h) = (96usize, 80usize);
    for &(cx, cy, s) in &[(47.3f64, 41.6f64, 4.0f64), (40.0, 38.5, 7.0)] {
        let data: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                (0.1 + 0.7 * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp()) as f32
            })
            .collect();
        let f = Sift::new(SiftOptions::default()).extract_features(w, h, &data).expect("extract");
        let best = f
            .keypoints
            .iter()
            .min_by(|a, b| {
                let da = (a.xy.x as f64 - cx).hypot(a.xy.y as f64 - cy);
                let db = (b.xy.x as f64 - cx).hypot(b.xy.y as f64 - cy);
                da.total_cmp(&db)
            })
            .expect("the blob is detected");
        let d = (best.xy.x as f64 - cx).hypot(best.xy.y as f64 - cy);
        let ratio = best.scale as f64 / (s * 2f64.powf(-1.0 / 6.0));
        eprintln!(
            "blob ({cx}, {cy}, {s}): {} keypoints, nearest at distance {d:.3}, scale ratio {ratio:.3}",
            f.keypoints.len()
        );
        assert!(d < 0.05, "blob centre off by {d} px");
        assert!((ratio - 1.0).abs() < 0.05, "blob scale {} for s = {s} (ratio to s/√k: {ratio})", best.scale);
    }
}
