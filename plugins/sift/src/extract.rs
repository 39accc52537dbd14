//! The extraction driver: COLMAP's `SiftCPUFeatureExtractor::Extract` around VLFeat's
//! `vl_sift_process_first_octave` / `vl_sift_process_next_octave` / `vl_sift_detect`.
//!
//! Scale space (VLFeat): `S` levels per octave, `s_min = -1`, `s_max = S + 1`, `σ_k = 2^{1/S}`,
//! `σ₀ = 1.6 σ_k`, nominal input smoothing `σ_n = 0.5`. The first octave `o_min` is the input
//! up-/down-sampled by `2^{-o_min}`, smoothed from `σ_n 2^{-o_min}` to `σ₀ σ_k^{s_min}`; level `s`
//! follows from level `s-1` by an incremental blur `σ₀ √(1 - σ_k^{-2}) σ_k^s`; the next octave starts
//! from level `s_min + S` of the previous one taken at every other pixel.
//!
//! Features (COLMAP): keypoints are grouped by (octave, DoG level) in detection order. Walking the
//! groups from the coarsest back, the keypoint counts (before orientation assignment) are summed;
//! the first group at which the sum exceeds `max_num_features` is the finest group kept. Each kept
//! keypoint yields one feature per orientation, up to `max_num_orientations` (VLFeat's order), at
//! COLMAP pixel coordinates `(x + ½, y + ½)`, scale σ, and the orientation wrapped to `(-π, π]`
//! (COLMAP stores the frame as an affine matrix and reads the angle back with `atan2`).
//!
//! Work is done one octave at a time; only the three Gaussian levels that carry keypoints
//! (`s = 0..S-1`) are kept until the truncation is known, and orientation/descriptor work is spent
//! only on the kept groups (COLMAP computes and then discards the others; the result is the same).

use gluemap_core::pipeline::stages::{Features, Keypoint};
use nalgebra::Vector2;
use rayon::prelude::*;

use crate::descriptor::{colmap_normalize, raw_descriptor, to_colmap_bytes, DESCRIPTOR_DIM};
use crate::detect::{detect_octave, Detection, ScaleParams};
use crate::fastmath::ExpnTable;
use crate::orientation::{compute_gradient, keypoint_orientations, Gradient};
use crate::scale_space::{downsample2, gaussian_kernel, resize, smooth, upsample2, Plane};
use crate::{SiftError, SiftOptions};

/// Descriptor magnification factor `m` (VLFeat default, used by COLMAP).
const MAGNIF: f64 = 3.0;

/// One octave's keypoint-bearing levels and its detections.
struct OctaveResult {
    o: i32,
    /// `levels[li]` is `G_{s_min + li}`; only `s_min+1 ..= s_max-2` are kept (`None` otherwise).
    levels: Vec<Option<Plane>>,
    detections: Vec<Detection>,
}

/// A feature before COLMAP's descriptor post-processing.
struct RawFeature {
    det: Detection,
    angle: f64,
    /// `None` when VLFeat leaves the descriptor buffer untouched (keypoint on the last row).
    descr: Option<Box<[f32; DESCRIPTOR_DIM]>>,
}

/// Extracts SIFT features from a row-major image with values in [0, 1].
pub(crate) fn extract(width: usize, height: usize, data: &[f32], opts: &SiftOptions) -> Result<Features, SiftError> {
    opts.validate()?;
    if width == 0 || height == 0 {
        return Err(SiftError::InvalidImage(format!("image has zero size ({width}x{height})")));
    }
    if data.len() != width * height {
        return Err(SiftError::InvalidImage(format!(
            "image buffer has {} values, expected {width}x{height} = {}",
            data.len(),
            width * height
        )));
    }
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(SiftError::InvalidImage(format!(
            "pixel ({}, {}) is not finite ({})",
            i % width,
            i / width,
            data[i]
        )));
    }
    let full = Plane { w: width, h: height, data: data.to_vec() };
    // COLMAP's image resizer: fit the larger side into max_image_size (truncating the new size).
    let (image, scale_x, scale_y) = if opts.max_image_size > 0 && width.max(height) > opts.max_image_size {
        let scale = opts.max_image_size as f64 / width.max(height) as f64;
        let nw = ((width as f64 * scale) as usize).max(1);
        let nh = ((height as f64 * scale) as usize).max(1);
        let small = resize(&full, nw, nh);
        (small, width as f32 / nw as f32, height as f32 / nh as f32)
    } else {
        (full, 1.0f32, 1.0f32)
    };
    let octaves = build_and_detect(image, opts);
    let raw = describe(octaves, opts);
    Ok(finish(raw, opts, scale_x, scale_y))
}

fn scale_params(opts: &SiftOptions) -> (ScaleParams, f64, f64) {
    let s = opts.octave_resolution as i32;
    let sigmak = 2f64.powf(1.0 / s as f64);
    let sigma0 = 1.6 * sigmak;
    let dsigma0 = sigma0 * (1.0 - 1.0 / (sigmak * sigmak)).sqrt();
    let p = ScaleParams {
        s,
        s_min: -1,
        s_max: s + 1,
        sigma0,
        peak_thresh: opts.peak_threshold,
        edge_thresh: opts.edge_threshold,
    };
    (p, sigmak, dsigma0)
}

/// Builds the octaves one by one, detects their keypoints and keeps the keypoint-bearing levels.
fn build_and_detect(image: Plane, opts: &SiftOptions) -> Vec<OctaveResult> {
    let (p, sigmak, dsigma0) = scale_params(opts);
    let o_min = opts.first_octave;
    let nlevels = (p.s_max - p.s_min + 1) as usize;
    let s_best = (p.s_min + p.s).min(p.s_max);
    let mut tmp = Vec::new();
    let mut results = Vec::new();

    // First octave base.
    let mut base = if o_min < 0 {
        let mut b = upsample2(&image);
        for _ in 0..(-o_min - 1) {
            b = upsample2(&b);
        }
        b
    } else {
        let mut b = image;
        for _ in 0..o_min {
            b = downsample2(&b);
        }
        b
    };
    {
        let sa = p.sigma0 * sigmak.powi(p.s_min);
        let sb = 0.5 * 2f64.powi(-o_min);
        if sa > sb {
            base = smoothed(&base, (sa * sa - sb * sb).sqrt(), &mut tmp);
        }
    }
    for o in o_min..o_min + opts.num_octaves as i32 {
        if base.w == 0 || base.h == 0 {
            break;
        }
        if o > o_min {
            // vl_sift_process_next_octave: the base is already level s_best of the previous octave,
            // downsampled; smooth only if s_min asks for more blur (never for s_min = -1).
            let sa = p.sigma0 * (sigmak as f32).powf(p.s_min as f32) as f64;
            let sb = p.sigma0 * (sigmak as f32).powf((s_best - p.s) as f32) as f64;
            if sa > sb {
                base = smoothed(&base, (sa * sa - sb * sb).sqrt(), &mut tmp);
            }
        }
        let mut levels: Vec<Plane> = Vec::with_capacity(nlevels);
        levels.push(base);
        for s in p.s_min + 1..=p.s_max {
            let sd = dsigma0 * sigmak.powi(s);
            let next = smoothed(levels.last().expect("level s-1 exists"), sd, &mut tmp);
            levels.push(next);
        }
        let detections = detect_octave(&levels, o, &p);
        base = downsample2(&levels[(s_best - p.s_min) as usize]);
        let keep = |li: usize| {
            let s = p.s_min + li as i32;
            s > p.s_min && s < p.s_max - 1
        };
        let levels: Vec<Option<Plane>> =
            levels.into_iter().enumerate().map(|(li, l)| if keep(li) { Some(l) } else { None }).collect();
        results.push(OctaveResult { o, levels, detections });
    }
    results
}

fn smoothed(src: &Plane, sigma: f64, tmp: &mut Vec<f32>) -> Plane {
    let kernel = gaussian_kernel(sigma);
    let mut dst = Plane::new(0, 0);
    smooth(src, &mut dst, tmp, &kernel);
    dst
}

/// Applies COLMAP's level truncation, then computes orientations and raw descriptors of the kept
/// groups (in order).
fn describe(octaves: Vec<OctaveResult>, opts: &SiftOptions) -> Vec<Vec<RawFeature>> {
    // Groups (octave index, start, end) of consecutive detections with the same level.
    let mut groups: Vec<(usize, usize, usize)> = Vec::new();
    for (oi, oct) in octaves.iter().enumerate() {
        let mut start = 0;
        for i in 1..=oct.detections.len() {
            if i == oct.detections.len() || oct.detections[i].is != oct.detections[start].is {
                groups.push((oi, start, i));
                start = i;
            }
        }
    }
    let mut first_kept = 0;
    let mut count = 0usize;
    for (gi, &(_, a, b)) in groups.iter().enumerate().rev() {
        count += b - a;
        if count > opts.max_num_features {
            first_kept = gi;
            break;
        }
    }
    let expn = ExpnTable::new();
    let mut grad = Gradient::empty();
    let mut per_octave: Vec<Vec<RawFeature>> = Vec::new();
    let (p, _, _) = scale_params(opts);
    let mut octaves: Vec<Option<OctaveResult>> = octaves.into_iter().map(Some).collect();
    let mut current: Option<usize> = None;
    for &(oi, a, b) in &groups[first_kept..] {
        if current != Some(oi) {
            if let Some(prev) = current {
                octaves[prev] = None; // free the previous octave's levels
            }
            current = Some(oi);
            per_octave.push(Vec::new());
        }
        let oct = octaves[oi].as_ref().expect("octave still alive");
        let is = oct.detections[a].is;
        let level = oct.levels[(is - p.s_min) as usize].as_ref().expect("keypoint levels are kept");
        compute_gradient(level, &mut grad);
        let xper = 2f64.powi(oct.o);
        let grad_ref = &grad;
        let expn_ref = &expn;
        let feats: Vec<Vec<RawFeature>> = oct.detections[a..b]
            .par_iter()
            .with_min_len(16)
            .map(|det| {
                let (x, y, sigma) = (det.x as f64 / xper, det.y as f64 / xper, det.sigma as f64 / xper);
                let mut angles = [0.0f64; 4];
                let n =
                    if opts.upright { 1 } else { keypoint_orientations(grad_ref, expn_ref, x, y, sigma, &mut angles) };
                angles[..n.min(opts.max_num_orientations)]
                    .iter()
                    .map(|&angle| {
                        let mut d = Box::new([0.0f32; DESCRIPTOR_DIM]);
                        let ok = raw_descriptor(grad_ref, expn_ref, x, y, sigma, angle, MAGNIF, &mut d);
                        RawFeature { det: *det, angle, descr: ok.then_some(d) }
                    })
                    .collect()
            })
            .collect();
        per_octave.last_mut().expect("pushed above").extend(feats.into_iter().flatten());
    }
    per_octave
}

/// COLMAP's descriptor post-processing and keypoint conversion (to original-image pixels).
fn finish(raw: Vec<Vec<RawFeature>>, opts: &SiftOptions, scale_x: f32, scale_y: f32) -> Features {
    let n: usize = raw.iter().map(|v| v.len()).sum();
    let mut keypoints = Vec::with_capacity(n);
    let mut descriptors = vec![0u8; n * DESCRIPTOR_DIM];
    let mut k = 0;
    let scale_mean = (scale_x + scale_y) / 2.0;
    for octave in raw {
        // COLMAP reuses one float buffer per octave; a descriptor VLFeat skips keeps its last content.
        let mut state = [0.0f32; DESCRIPTOR_DIM];
        for f in octave {
            if let Some(d) = f.descr {
                state = *d;
            }
            colmap_normalize(&mut state, opts.normalization);
            to_colmap_bytes(&state, &mut descriptors[k * DESCRIPTOR_DIM..(k + 1) * DESCRIPTOR_DIM]);
            let mut angle = f.angle as f32;
            if angle > std::f32::consts::PI {
                angle -= 2.0 * std::f32::consts::PI;
            }
            keypoints.push(Keypoint {
                xy: Vector2::new((f.det.x + 0.5) * scale_x, (f.det.y + 0.5) * scale_y),
                scale: f.det.sigma * scale_mean,
                orientation: angle,
            });
            k += 1;
        }
    }
    Features { keypoints, descriptor_dim: DESCRIPTOR_DIM, descriptors }
}
