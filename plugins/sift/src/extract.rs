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

use crate::descriptor::{colmap_normalize, raw_descriptor, to_colmap_bytes, DescriptorScratch, DESCRIPTOR_DIM};
use crate::detect::{detect_octave, Detection, ScaleParams};
use crate::fastmath::ExpnTable;
use crate::orientation::{compute_gradient_rows, keypoint_orientations, rows_read_by, Gradient};
use crate::scale_space::{downsample2, gaussian_kernel, resize, smooth, upsample2, BufferPool, Plane};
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
pub(crate) fn extract(
    width: usize,
    height: usize,
    data: &[f32],
    opts: &SiftOptions,
    pool: &BufferPool,
) -> Result<Features, SiftError> {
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
    let mut full = pool.plane(width, height);
    full.data.copy_from_slice(data);
    // COLMAP's image resizer: fit the larger side into max_image_size (truncating the new size).
    let (image, scale_x, scale_y) = if opts.max_image_size > 0 && width.max(height) > opts.max_image_size {
        let scale = opts.max_image_size as f64 / width.max(height) as f64;
        let nw = ((width as f64 * scale) as usize).max(1);
        let nh = ((height as f64 * scale) as usize).max(1);
        let small = resize(&full, nw, nh);
        pool.give(full.data);
        (small, width as f32 / nw as f32, height as f32 / nh as f32)
    } else {
        (full, 1.0f32, 1.0f32)
    };
    let octaves = build_and_detect(image, opts, pool);
    let raw = describe(octaves, opts, pool);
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
fn build_and_detect(image: Plane, opts: &SiftOptions, pool: &BufferPool) -> Vec<OctaveResult> {
    let (p, sigmak, dsigma0) = scale_params(opts);
    let o_min = opts.first_octave;
    let nlevels = (p.s_max - p.s_min + 1) as usize;
    let s_best = (p.s_min + p.s).min(p.s_max);
    let mut tmp = Vec::new();
    let mut results = Vec::new();

    // First octave base.
    let mut base = if o_min < 0 {
        let mut b = upsample2(&image, pool);
        pool.give(image.data);
        for _ in 0..(-o_min - 1) {
            let next = upsample2(&b, pool);
            pool.give(std::mem::replace(&mut b, next).data);
        }
        b
    } else {
        let mut b = image;
        for _ in 0..o_min {
            let next = downsample2(&b, pool);
            pool.give(std::mem::replace(&mut b, next).data);
        }
        b
    };
    {
        let sa = p.sigma0 * sigmak.powi(p.s_min);
        let sb = 0.5 * 2f64.powi(-o_min);
        if sa > sb {
            let next = smoothed(&base, (sa * sa - sb * sb).sqrt(), &mut tmp, pool);
            pool.give(std::mem::replace(&mut base, next).data);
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
                let next = smoothed(&base, (sa * sa - sb * sb).sqrt(), &mut tmp, pool);
                pool.give(std::mem::replace(&mut base, next).data);
            }
        }
        let mut levels: Vec<Plane> = Vec::with_capacity(nlevels);
        levels.push(base);
        for s in p.s_min + 1..=p.s_max {
            let sd = dsigma0 * sigmak.powi(s);
            let next = smoothed(levels.last().expect("level s-1 exists"), sd, &mut tmp, pool);
            levels.push(next);
        }
        let detections = detect_octave(&levels, o, &p);
        base = downsample2(&levels[(s_best - p.s_min) as usize], pool);
        let keep = |li: usize| {
            let s = p.s_min + li as i32;
            s > p.s_min && s < p.s_max - 1
        };
        let levels: Vec<Option<Plane>> = levels
            .into_iter()
            .enumerate()
            .map(|(li, l)| {
                if keep(li) {
                    Some(l)
                } else {
                    pool.give(l.data);
                    None
                }
            })
            .collect();
        results.push(OctaveResult { o, levels, detections });
    }
    pool.give(base.data);
    pool.give(tmp);
    results
}

fn smoothed(src: &Plane, sigma: f64, tmp: &mut Vec<f32>, pool: &BufferPool) -> Plane {
    let kernel = gaussian_kernel(sigma);
    if tmp.capacity() < src.w * src.h {
        pool.give(std::mem::replace(tmp, pool.take(src.w * src.h)));
    }
    let mut dst = pool.plane(src.w, src.h);
    smooth(src, &mut dst, tmp, &kernel);
    dst
}

/// Applies COLMAP's level truncation, then computes orientations and raw descriptors of the kept
/// groups (in order).
fn describe(octaves: Vec<OctaveResult>, opts: &SiftOptions, pool: &BufferPool) -> Vec<Vec<RawFeature>> {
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
    let mut grad = Gradient { w: 0, h: 0, data: Vec::new() };
    let mut per_octave: Vec<Vec<RawFeature>> = Vec::new();
    let (p, _, _) = scale_params(opts);
    let mut octaves: Vec<Option<OctaveResult>> = octaves.into_iter().map(Some).collect();
    let mut current: Option<usize> = None;
    let mut rows_needed: Vec<bool> = Vec::new();
    for &(oi, a, b) in &groups[first_kept..] {
        if current != Some(oi) {
            if let Some(prev) = current {
                release(octaves[prev].take(), pool); // the previous octave's levels are done
            }
            current = Some(oi);
            per_octave.push(Vec::new());
        }
        let oct = octaves[oi].as_ref().expect("octave still alive");
        let is = oct.detections[a].is;
        let level = oct.levels[(is - p.s_min) as usize].as_ref().expect("keypoint levels are kept");
        if grad.data.capacity() < 2 * level.w * level.h {
            pool.give(std::mem::replace(&mut grad.data, pool.take(2 * level.w * level.h)));
        }
        let xper = 2f64.powi(oct.o);
        rows_needed.clear();
        rows_needed.resize(level.h, false);
        for det in &oct.detections[a..b] {
            rows_read_by(det.y as f64 / xper, det.sigma as f64 / xper, MAGNIF, &mut rows_needed);
        }
        compute_gradient_rows(level, &mut grad, &rows_needed);
        let grad_ref = &grad;
        let expn_ref = &expn;
        let feats: Vec<Vec<RawFeature>> = oct.detections[a..b]
            .par_iter()
            .with_min_len(16)
            .map_init(DescriptorScratch::default, |scratch, det| {
                let (x, y, sigma) = (det.x as f64 / xper, det.y as f64 / xper, det.sigma as f64 / xper);
                let mut angles = [0.0f64; 4];
                let n =
                    if opts.upright { 1 } else { keypoint_orientations(grad_ref, expn_ref, x, y, sigma, &mut angles) };
                angles[..n.min(opts.max_num_orientations)]
                    .iter()
                    .map(|&angle| {
                        let mut d = Box::new([0.0f32; DESCRIPTOR_DIM]);
                        let ok = raw_descriptor(grad_ref, expn_ref, x, y, sigma, angle, MAGNIF, scratch, &mut d);
                        RawFeature { det: *det, angle, descr: ok.then_some(d) }
                    })
                    .collect()
            })
            .collect();
        per_octave.last_mut().expect("pushed above").extend(feats.into_iter().flatten());
    }
    for oct in octaves {
        release(oct, pool);
    }
    pool.give(grad.data);
    per_octave
}

fn release(octave: Option<OctaveResult>, pool: &BufferPool) {
    for level in octave.into_iter().flat_map(|o| o.levels).flatten() {
        pool.give(level.data);
    }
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A deterministic textured test image: Gaussian blobs of varied size, contrast and position.
    pub(crate) fn blobs(w: usize, h: usize, n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let blobs: Vec<(f64, f64, f64, f64)> =
            (0..n).map(|_| (next() * w as f64, next() * h as f64, 1.5 + 6.0 * next(), next() - 0.5)).collect();
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                let v: f64 = blobs
                    .iter()
                    .map(|&(cx, cy, s, a)| a * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * s * s)).exp())
                    .sum();
                (0.5 + 0.5 * v).clamp(0.0, 1.0) as f32
            })
            .collect()
    }

    #[test]
    fn max_image_size_equals_extracting_on_the_resampled_image() {
        let (w, h) = (240, 180);
        let data = blobs(w, h, 60, 7);
        let opts = SiftOptions { max_image_size: 120, ..Default::default() };
        let pool = BufferPool::default();
        let limited = extract(w, h, &data, &opts, &pool).expect("limited");
        let small = resize(&Plane { w, h, data: data.clone() }, 120, 90);
        let direct = extract(120, 90, &small.data, &SiftOptions { max_image_size: 0, ..Default::default() }, &pool)
            .expect("direct");
        assert!(limited.keypoints.len() > 20);
        assert_eq!(limited.keypoints.len(), direct.keypoints.len());
        assert_eq!(limited.descriptors, direct.descriptors);
        for (a, b) in limited.keypoints.iter().zip(&direct.keypoints) {
            assert_eq!(a.xy, b.xy * 2.0);
            assert_eq!(a.scale, b.scale * 2.0);
            assert_eq!(a.orientation, b.orientation);
        }
    }

    /// Orientations and descriptors read only the gradient rows [`rows_read_by`] marks: with every
    /// other row NaN they are bit-identical to the ones on the full gradient field (keypoints near
    /// all four borders, small and large scales, several angles).
    #[test]
    fn keypoints_read_only_the_gradient_rows_marked_for_them() {
        use crate::orientation::compute_gradient;
        let (w, h) = (90, 120);
        let level = Plane { w, h, data: blobs(w, h, 50, 3) };
        let mut full = Gradient { w: 0, h: 0, data: Vec::new() };
        compute_gradient(&level, &mut full);
        let expn = ExpnTable::new();
        let mut scratch = DescriptorScratch::default();
        let mut skipped = 0;
        for &(x, y, sigma) in
            &[(45.2, 60.7, 1.3), (3.0, 2.4, 1.1), (80.6, 117.2, 2.0), (44.0, 10.5, 3.7), (20.1, 95.9, 0.8)]
        {
            let mut rows = vec![false; h];
            rows_read_by(y, sigma, MAGNIF, &mut rows);
            skipped += rows.iter().filter(|&&r| !r).count();
            let mut part = Gradient { w: 0, h: 0, data: vec![f32::NAN; 2 * w * h] };
            compute_gradient_rows(&level, &mut part, &rows);
            for (y, &r) in rows.iter().enumerate() {
                if !r {
                    part.data[2 * w * y..2 * w * (y + 1)].fill(f32::NAN);
                }
            }
            let (mut a_full, mut a_part) = ([0.0f64; 4], [0.0f64; 4]);
            let n = keypoint_orientations(&full, &expn, x, y, sigma, &mut a_full);
            assert_eq!(n, keypoint_orientations(&part, &expn, x, y, sigma, &mut a_part));
            assert!(n > 0, "keypoint ({x}, {y}) has an orientation");
            assert_eq!(a_full, a_part);
            for angle in a_full[..n].iter().copied().chain([0.0, 2.5]) {
                let (mut d_full, mut d_part) = ([0.0f32; DESCRIPTOR_DIM], [0.0f32; DESCRIPTOR_DIM]);
                let ok = raw_descriptor(&full, &expn, x, y, sigma, angle, MAGNIF, &mut scratch, &mut d_full);
                assert_eq!(ok, raw_descriptor(&part, &expn, x, y, sigma, angle, MAGNIF, &mut scratch, &mut d_part));
                assert!(d_full.iter().all(|v| v.is_finite()));
                assert_eq!(d_full, d_part, "keypoint ({x}, {y}, {sigma}), angle {angle}");
            }
        }
        assert!(skipped > 3 * h, "the windows leave most rows out: {skipped} of {}", 5 * h);
    }

    /// The truncation rule, checked on the groups themselves: the kept detections are the last
    /// groups, their count exceeds max_num_features, and without the first kept group it would not.
    #[test]
    fn truncation_keeps_the_shortest_group_suffix_exceeding_the_limit() {
        let (w, h) = (200, 160);
        let data = blobs(w, h, 400, 3);
        for max in [5usize, 30, 80] {
            let opts = SiftOptions { max_num_features: max, ..Default::default() };
            let pool = BufferPool::default();
            let octaves = build_and_detect(Plane { w, h, data: data.clone() }, &opts, &pool);
            let mut sizes = Vec::new();
            for oct in &octaves {
                let mut run = 0;
                for (i, d) in oct.detections.iter().enumerate() {
                    if i > 0 && d.is != oct.detections[i - 1].is {
                        sizes.push(run);
                        run = 0;
                    }
                    run += 1;
                }
                if run > 0 {
                    sizes.push(run);
                }
            }
            let total: usize = sizes.iter().sum();
            assert!(total > 100, "test image too plain: {total} detections");
            let kept: usize = describe(octaves, &opts, &pool)
                .iter()
                .flatten()
                .map(|f| (f.det.x, f.det.y, f.det.sigma))
                .fold((0usize, None), |(n, prev), k| if prev == Some(k) { (n, prev) } else { (n + 1, Some(k)) })
                .0;
            // Suffix sums of the group sizes: the kept count is the first that exceeds max.
            let mut acc = 0;
            let mut expected = total;
            for &s in sizes.iter().rev() {
                acc += s;
                if acc > max {
                    expected = acc;
                    break;
                }
            }
            // Keypoints without an orientation produce no feature; allow for those.
            assert!(
                kept <= expected && kept + expected / 50 + 1 >= expected,
                "max {max}: kept {kept}, expected {expected}"
            );
            assert!(expected > max || expected == total);
        }
    }
}
