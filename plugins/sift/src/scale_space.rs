//! Image operations of the Gaussian scale space (VLFeat `sift.c`: `_vl_sift_smooth`,
//! `copy_and_upsample_rows`, `copy_and_downsample`; `imopv.c`: `vl_imconvcol_vf`).
//!
//! The Gaussian kernel is VLFeat's: radius `W = max(⌈4σ⌉, 1)`, taps `g_j = exp(-½ (j/σ)²)` for
//! `j = -W..=W` computed in single precision and normalised by their (single precision) sum. The
//! separable convolution runs first along columns, then along rows, with edge replication
//! ("padding by continuity"); each output accumulates its taps in VLFeat's order (top to bottom, left
//! to right) with separate multiplies and adds, so the levels match VLFeat's to the last bit on
//! IEEE hardware. The loops are written so LLVM vectorizes them across pixels; on x86-64 an
//! AVX2 copy is selected at run time.

use std::sync::Mutex;

use rayon::prelude::*;

/// A single-channel f32 image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Plane {
    pub w: usize,
    pub h: usize,
    pub data: Vec<f32>,
}

impl Plane {
    pub(crate) fn new(w: usize, h: usize) -> Self {
        Self { w, h, data: vec![0.0; w * h] }
    }

    #[cfg(test)]
    pub(crate) fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.w + x]
    }

    #[inline(always)]
    pub(crate) fn row(&self, y: usize) -> &[f32] {
        &self.data[y * self.w..(y + 1) * self.w]
    }
}

/// Most buffers a [`BufferPool`] keeps (one extraction at the default options holds ~10 at once).
const MAX_POOLED: usize = 24;

/// Image buffers reused across the levels, octaves and images of one extractor. Fresh multi-MB
/// allocations are served by `mmap` and page-faulted (zeroed by the kernel) on first touch; for a
/// 3200-pixel image that costs as much system time as the whole blur. Taking a pooled buffer costs a
/// `memset` instead.
#[derive(Default)]
pub(crate) struct BufferPool {
    bufs: Mutex<Vec<Vec<f32>>>,
}

impl std::fmt::Debug for BufferPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.bufs.lock().map(|b| b.len()).unwrap_or(0);
        f.debug_struct("BufferPool").field("buffers", &n).finish()
    }
}

impl BufferPool {
    /// A buffer of `len` values: the smallest pooled one that is large enough, or a new (zeroed)
    /// one. A pooled buffer keeps its old values (it is not cleared: every caller overwrites all of
    /// it, and zeroing tens of MB per image cost 3 % of the extraction).
    pub(crate) fn take(&self, len: usize) -> Vec<f32> {
        let pooled = {
            let mut bufs = self.bufs.lock().unwrap_or_else(|e| e.into_inner());
            let pick = bufs
                .iter()
                .enumerate()
                .filter(|(_, v)| v.capacity() >= len)
                .min_by_key(|(_, v)| v.capacity())
                .map(|(i, _)| i);
            pick.map(|i| bufs.swap_remove(i))
        };
        let mut v = pooled.unwrap_or_default();
        v.truncate(len);
        v.resize(len, 0.0);
        v
    }

    /// A `w × h` plane of unspecified values (see [`BufferPool::take`]).
    pub(crate) fn plane(&self, w: usize, h: usize) -> Plane {
        Plane { w, h, data: self.take(w * h) }
    }

    /// Returns a buffer to the pool (the smallest one is dropped beyond [`MAX_POOLED`]).
    pub(crate) fn give(&self, v: Vec<f32>) {
        if v.capacity() == 0 {
            return;
        }
        let mut bufs = self.bufs.lock().unwrap_or_else(|e| e.into_inner());
        bufs.push(v);
        if bufs.len() > MAX_POOLED {
            if let Some(i) = bufs.iter().enumerate().min_by_key(|(_, v)| v.capacity()).map(|(i, _)| i) {
                bufs.swap_remove(i);
            }
        }
    }

    /// Frees all pooled buffers.
    pub(crate) fn clear(&self) {
        self.bufs.lock().unwrap_or_else(|e| e.into_inner()).clear();
    }
}

/// VLFeat's Gaussian filter taps for standard deviation `sigma` (see the module docs).
pub(crate) fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let radius = ((4.0 * sigma).ceil() as i64).max(1);
    let n = (2 * radius + 1) as usize;
    let mut taps = Vec::with_capacity(n);
    let mut acc = 0.0f32;
    for j in 0..n as i64 {
        let d = (j - radius) as f32 / sigma as f32;
        let g = (-0.5 * (d * d) as f64).exp() as f32;
        acc += g;
        taps.push(g);
    }
    for t in &mut taps {
        *t /= acc;
    }
    taps
}

/// Rows per parallel task in the convolution passes.
const BAND: usize = 8;

/// `dst = g_σ * src` (separable, edge replication). `tmp` is scratch of the same size.
pub(crate) fn smooth(src: &Plane, dst: &mut Plane, tmp: &mut Vec<f32>, kernel: &[f32]) {
    let (w, h) = (src.w, src.h);
    debug_assert_eq!(kernel.len() % 2, 1);
    dst.w = w;
    dst.h = h;
    dst.data.resize(w * h, 0.0);
    tmp.resize(w * h, 0.0);
    if w == 0 || h == 0 {
        return;
    }
    // Vertical pass: src -> tmp.
    tmp.par_chunks_mut(BAND * w).enumerate().for_each(|(band, out)| {
        for (r, out_row) in out.chunks_exact_mut(w).enumerate() {
            vertical_row(&src.data, w, h, band * BAND + r, kernel, out_row);
        }
    });
    // Horizontal pass: tmp -> dst.
    let radius = kernel.len() / 2;
    let tmp_ref: &[f32] = tmp;
    dst.data.par_chunks_mut(BAND * w).enumerate().for_each_init(
        || vec![0.0f32; w + 2 * radius],
        |pad, (band, out)| {
            for (r, out_row) in out.chunks_exact_mut(w).enumerate() {
                let y = band * BAND + r;
                horizontal_row(&tmp_ref[y * w..(y + 1) * w], kernel, pad, out_row);
            }
        },
    );
}

/// Output pixels per register-blocked chunk of the convolution loops (8 AVX2 registers).
const CHUNK: usize = 64;

#[inline(always)]
fn vertical_row_impl(src: &[f32], w: usize, h: usize, y: usize, kernel: &[f32], out: &mut [f32]) {
    let radius = (kernel.len() / 2) as isize;
    let row_at = |j: usize| {
        let yy = (y as isize + j as isize - radius).clamp(0, h as isize - 1) as usize;
        &src[yy * w..yy * w + w]
    };
    // Register-blocked chunks: all taps of CHUNK outputs accumulate in registers, in tap order.
    let full = w / CHUNK * CHUNK;
    for start in (0..full).step_by(CHUNK) {
        let mut acc = [0.0f32; CHUNK];
        for (j, &c) in kernel.iter().enumerate() {
            let row: &[f32; CHUNK] = row_at(j)[start..start + CHUNK].try_into().expect("chunk");
            for i in 0..CHUNK {
                acc[i] += row[i] * c;
            }
        }
        out[start..start + CHUNK].copy_from_slice(&acc);
    }
    let tail = &mut out[full..];
    tail.fill(0.0);
    for (j, &c) in kernel.iter().enumerate() {
        for (o, &v) in tail.iter_mut().zip(&row_at(j)[full..]) {
            *o += v * c;
        }
    }
}

#[inline(always)]
fn horizontal_row_impl(row: &[f32], kernel: &[f32], pad: &mut [f32], out: &mut [f32]) {
    let w = row.len();
    let radius = kernel.len() / 2;
    let (first, last) = (row[0], row[w - 1]);
    pad[..radius].fill(first);
    pad[radius..radius + w].copy_from_slice(row);
    pad[radius + w..radius + w + radius].fill(last);
    let full = w / CHUNK * CHUNK;
    for start in (0..full).step_by(CHUNK) {
        let mut acc = [0.0f32; CHUNK];
        for (j, &c) in kernel.iter().enumerate() {
            let shifted: &[f32; CHUNK] = pad[start + j..start + j + CHUNK].try_into().expect("chunk");
            for i in 0..CHUNK {
                acc[i] += shifted[i] * c;
            }
        }
        out[start..start + CHUNK].copy_from_slice(&acc);
    }
    let tail = &mut out[full..];
    tail.fill(0.0);
    for (j, &c) in kernel.iter().enumerate() {
        for (o, &v) in tail.iter_mut().zip(&pad[full + j..w + j]) {
            *o += v * c;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn vertical_row_avx2(src: &[f32], w: usize, h: usize, y: usize, kernel: &[f32], out: &mut [f32]) {
    vertical_row_impl(src, w, h, y, kernel, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn horizontal_row_avx2(row: &[f32], kernel: &[f32], pad: &mut [f32], out: &mut [f32]) {
    horizontal_row_impl(row, kernel, pad, out)
}

#[inline]
pub(crate) fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the hand-written AVX2 kernels (extremum scan, descriptor sampling and accumulation)
/// run: the CPU has AVX2 and no test asked for the scalar reference on this thread
/// ([`with_scalar_kernels`]). The auto-vectorized loops (blur, gradient) only need [`has_avx2`].
#[inline]
pub(crate) fn use_avx2_kernels() -> bool {
    has_avx2() && !FORCE_SCALAR_KERNELS.with(|f| f.get())
}

thread_local! {
    /// Test hook of [`with_scalar_kernels`].
    static FORCE_SCALAR_KERNELS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with the scalar reference kernels on this thread (tests compare them bit for bit
/// with the AVX2 ones).
#[cfg(test)]
pub(crate) fn with_scalar_kernels<R>(f: impl FnOnce() -> R) -> R {
    FORCE_SCALAR_KERNELS.with(|c| c.set(true));
    let r = f();
    FORCE_SCALAR_KERNELS.with(|c| c.set(false));
    r
}

fn vertical_row(src: &[f32], w: usize, h: usize, y: usize, kernel: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { vertical_row_avx2(src, w, h, y, kernel, out) };
    }
    vertical_row_impl(src, w, h, y, kernel, out)
}

fn horizontal_row(row: &[f32], kernel: &[f32], pad: &mut [f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { horizontal_row_avx2(row, kernel, pad, out) };
    }
    horizontal_row_impl(row, kernel, pad, out)
}

/// VLFeat's `copy_and_upsample_rows` applied twice (rows, then columns): a 2× upsampling by linear
/// interpolation, `u(2i) = v(i)`, `u(2i+1) = ½(v(i) + v(i+1))`, the last sample replicated.
pub(crate) fn upsample2(src: &Plane, pool: &BufferPool) -> Plane {
    let (w, h) = (src.w, src.h);
    let (w2, h2) = (2 * w, 2 * h);
    // Along x.
    let mut ux = pool.plane(w2, h);
    ux.data.par_chunks_mut(w2).enumerate().for_each(|(y, out)| {
        let row = src.row(y);
        for x in 0..w.saturating_sub(1) {
            let (a, b) = (row[x], row[x + 1]);
            out[2 * x] = a;
            out[2 * x + 1] = (0.5 * (a + b) as f64) as f32;
        }
        out[w2 - 2] = row[w - 1];
        out[w2 - 1] = row[w - 1];
    });
    // Along y.
    let mut out = pool.plane(w2, h2);
    out.data.par_chunks_mut(2 * w2).enumerate().for_each(|(y, pair)| {
        let (even, odd) = pair.split_at_mut(w2);
        let a = ux.row(y);
        even.copy_from_slice(a);
        if y + 1 < h {
            let b = ux.row(y + 1);
            for ((o, &va), &vb) in odd.iter_mut().zip(a).zip(b) {
                *o = (0.5 * (va + vb) as f64) as f32;
            }
        } else {
            odd.copy_from_slice(a);
        }
    });
    pool.give(ux.data);
    out
}

/// VLFeat's `copy_and_downsample` by 2: `out(x, y) = in(2x, 2y)`, size `⌊w/2⌋ × ⌊h/2⌋`.
pub(crate) fn downsample2(src: &Plane, pool: &BufferPool) -> Plane {
    let (w, h) = (src.w / 2, src.h / 2);
    let mut out = pool.plane(w, h);
    if w == 0 || h == 0 {
        return out;
    }
    out.data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let s = src.row(2 * y);
        for (x, o) in row.iter_mut().enumerate() {
            *o = s[2 * x];
        }
    });
    out
}

/// Resamples `src` to `new_w × new_h` with an antialiased triangle (bilinear) filter whose support
/// grows with the reduction factor, like COLMAP's `Bitmap::Rescale` (bilinear) used by
/// `ScaleBitmap`/the image resizer before extraction. Pixel centres map as
/// `u_src = (u_dst + ½)·(w/new_w) - ½`.
pub(crate) fn resize(src: &Plane, new_w: usize, new_h: usize) -> Plane {
    let horiz = resample_weights(src.w, new_w);
    let vert = resample_weights(src.h, new_h);
    // Horizontal pass: src.h rows of new_w.
    let mut tmp = Plane::new(new_w, src.h);
    tmp.data.par_chunks_mut(new_w).enumerate().for_each(|(y, out)| {
        let row = src.row(y);
        for (o, (start, ws)) in out.iter_mut().zip(&horiz) {
            *o = ws.iter().enumerate().map(|(k, &c)| row[start + k] * c).sum();
        }
    });
    let mut out = Plane::new(new_w, new_h);
    out.data.par_chunks_mut(new_w).enumerate().for_each(|(y, out_row)| {
        let (start, ws) = &vert[y];
        out_row.fill(0.0);
        for (k, &c) in ws.iter().enumerate() {
            for (o, &v) in out_row.iter_mut().zip(tmp.row(start + k)) {
                *o += v * c;
            }
        }
    });
    out
}

/// Per output sample: first input index and normalised triangle-filter weights.
fn resample_weights(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = n_in as f64 / n_out as f64;
    let support = scale.max(1.0);
    (0..n_out)
        .map(|i| {
            let centre = (i as f64 + 0.5) * scale - 0.5;
            let lo = ((centre - support).floor() as i64 + 1).max(0);
            let hi = ((centre + support).ceil() as i64 - 1).min(n_in as i64 - 1);
            let mut ws: Vec<f64> = (lo..=hi).map(|j| (1.0 - ((j as f64 - centre) / support).abs()).max(0.0)).collect();
            let sum: f64 = ws.iter().sum();
            if sum <= 0.0 {
                // Only reachable when upsampling past the last sample: take the nearest one.
                return (centre.round().clamp(0.0, n_in as f64 - 1.0) as usize, vec![1.0]);
            }
            ws.iter_mut().for_each(|v| *v /= sum);
            (lo as usize, ws.into_iter().map(|v| v as f32).collect())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_is_normalised_symmetric_with_vlfeat_radius() {
        for &s in &[0.3, 1.2490, 1.6, 3.09] {
            let k = gaussian_kernel(s);
            let r = ((4.0 * s).ceil() as usize).max(1);
            assert_eq!(k.len(), 2 * r + 1);
            let sum: f32 = k.iter().sum();
            assert!((sum - 1.0).abs() < 1e-5);
            for j in 0..k.len() {
                assert_eq!(k[j], k[k.len() - 1 - j]);
            }
        }
    }

    #[test]
    fn smoothing_matches_a_direct_2d_sum_and_keeps_constants() {
        let (w, h) = (13, 9);
        let src = Plane { w, h, data: (0..w * h).map(|i| ((i * 37 % 11) as f32) / 10.0).collect() };
        let k = gaussian_kernel(1.3);
        let r = (k.len() / 2) as isize;
        let mut dst = Plane::new(0, 0);
        let mut tmp = Vec::new();
        smooth(&src, &mut dst, &mut tmp, &k);
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f64;
                for (i, &ky) in k.iter().enumerate() {
                    for (j, &kx) in k.iter().enumerate() {
                        let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
                        let xx = (x as isize + j as isize - r).clamp(0, w as isize - 1) as usize;
                        acc += (ky * kx) as f64 * src.at(xx, yy) as f64;
                    }
                }
                assert!((dst.at(x, y) as f64 - acc).abs() < 1e-5, "{x},{y}");
            }
        }
        let c = Plane { w, h, data: vec![0.25; w * h] };
        smooth(&c, &mut dst, &mut tmp, &k);
        assert!(dst.data.iter().all(|&v| (v - 0.25).abs() < 1e-6));
    }

    #[test]
    fn up_and_down_sampling_follow_vlfeat() {
        let src = Plane { w: 3, h: 2, data: vec![0.0, 1.0, 3.0, 2.0, 2.0, 2.0] };
        let pool = BufferPool::default();
        let up = upsample2(&src, &pool);
        assert_eq!((up.w, up.h), (6, 4));
        assert_eq!(up.row(0), &[0.0, 0.5, 1.0, 2.0, 3.0, 3.0]);
        assert_eq!(up.row(1), &[1.0, 1.25, 1.5, 2.0, 2.5, 2.5]);
        assert_eq!(up.row(2), &[2.0, 2.0, 2.0, 2.0, 2.0, 2.0]);
        assert_eq!(up.row(3), up.row(2));
        let down = downsample2(&up, &pool);
        assert_eq!((down.w, down.h), (3, 2));
        assert_eq!(down.row(0), &[0.0, 1.0, 3.0]);
        let odd = Plane { w: 5, h: 3, data: (0..15).map(|v| v as f32).collect() };
        let d = downsample2(&odd, &pool);
        // Pooled buffers come back sized (with their old values), growing with zeros.
        pool.give(vec![1.0; 1000]);
        let v = pool.take(10);
        assert_eq!(v, vec![1.0; 10]);
        assert!(v.capacity() >= 1000);
        pool.give(v);
        let v = pool.take(20);
        assert_eq!(&v[10..], &[0.0; 10]);
        assert_eq!((d.w, d.h), (2, 1));
        assert_eq!(d.data, vec![0.0, 2.0]);
    }

    #[test]
    fn resize_preserves_constants_and_ramps() {
        let (w, h) = (40, 20);
        let src = Plane { w, h, data: (0..w * h).map(|i| (i % w) as f32).collect() };
        let out = resize(&src, 16, 8);
        // A ramp maps to the ramp at the mapped pixel centres (away from the borders), up to the
        // first-moment error of a sampled tent at fractional offsets (< 0.02 px here).
        for x in 3..13 {
            let expected = (x as f32 + 0.5) * 2.5 - 0.5;
            assert!((out.at(x, 4) - expected).abs() < 0.02, "{x}: {} vs {expected}", out.at(x, 4));
        }
        let c = resize(&Plane { w, h, data: vec![0.7; w * h] }, 16, 8);
        assert!(c.data.iter().all(|&v| (v - 0.7).abs() < 1e-6));
    }
}
