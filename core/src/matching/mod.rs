//! Descriptor matching: nearest neighbours by descriptor dot product (a blocked integer GEMM),
//! mutual check, ratio test and maximum distance with COLMAP's defaults.
//!
//! Semantics are those of COLMAP's CPU brute-force SIFT matcher (`SiftCPUFeatureMatcher` with
//! `cpu_brute_force_matcher`, feature/sift.cc: `ComputeSiftDistanceMatrix(DOT_PRODUCT)`,
//! `FindBestMatchesOneWayBruteForce`, `FindBestMatchesBruteForce`):
//!
//! * `d(i, j) = a_i · b_j`, the integer dot product of the uint8 descriptors (values ≤ 255);
//! * per query `i`: the best (largest) and second-best `d`, the best's index being the first
//!   column reaching the maximum (see `top2.rs`);
//! * `dist = acos(min(d / 512², 1))` (SIFT descriptors have norm 512), in `f32`;
//! * reject if `best_dist > max_distance`; reject if `best_dist >= max_ratio · second_dist`
//!   (the `>=` rejects a tie between best and second);
//! * with `cross_check`, keep `(i, j)` only if `j`'s own best in `a` is `i` and passes the same
//!   tests; matches are listed in increasing `i`, the first `max_num_matches` kept.
//!
//! Speed: the dot products are an `n1 × n2 × 128` integer GEMM, fused with the best/second-best
//! reduction per row and per column so that nothing of size `n1 × n2` is materialised and the
//! cross check costs no second pass. Kernels ([`Kernel`]): AMX-INT8 tiles (`tdpbuud`), AVX-512
//! VNNI (`vpdpbusd`, u8 × i8 with the exact identity `a·b = a·(b − 128) + 128·Σa`), AVX2
//! (`vpmaddwd` on i16) and scalar, chosen at run time; all produce identical results (tested
//! against [`mod@reference`], itself checked against pycolmap's brute-force matcher, see README.md).

pub mod ivf;
mod kernels;
pub mod reference;
pub(crate) mod top2;

use rayon::prelude::*;

use top2::Top2;

pub use ivf::{match_indexed, Codebook, IndexedDescriptors, IvfOptions};
pub use reference::match_descriptors_reference;

/// COLMAP's `SiftMatchingOptions` (pycolmap 4.2.1 defaults) as far as the matcher itself uses them.
#[derive(Debug, Clone, PartialEq)]
pub struct SiftMatchingOptions {
    /// Lowe's ratio test on angular distances: keep if `best < max_ratio · second`.
    pub max_ratio: f64,
    /// Maximum angular distance `acos(a·b / 512²)` of the best match, radians.
    pub max_distance: f64,
    /// Keep only mutual nearest neighbours.
    pub cross_check: bool,
    /// Keep at most this many matches (the first, in query order).
    pub max_num_matches: usize,
}

impl Default for SiftMatchingOptions {
    fn default() -> Self {
        Self { max_ratio: 0.8, max_distance: 0.7, cross_check: true, max_num_matches: 32768 }
    }
}

/// Why descriptors could not be prepared.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MatchingError {
    #[error("descriptor dimension must be positive")]
    ZeroDimension,
    #[error("descriptor array of {len} bytes is not a whole number of {dim}-byte rows")]
    RaggedDescriptors { len: usize, dim: usize },
    #[error("descriptor kernel {0:?} is not supported by this CPU")]
    KernelUnavailable(Kernel),
    #[error("cannot match descriptors of dimension {0} against dimension {1}")]
    DimensionMismatch(usize, usize),
}

/// Environment variable that forces a descriptor kernel (see [`Kernel::detect`]).
pub const KERNEL_ENV: &str = "GLUEMAP_MATCHING_KERNEL";

/// The inner loop used for the dot products; [`Kernel::detect`] picks the fastest available.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// Intel AMX-INT8 tiles (`tdpbuud`, 16384 multiply-adds per instruction) with AVX-512
    /// reductions; needs Linux to grant the tile state to the process.
    Amx,
    /// AVX-512 F/BW + VNNI: `vpdpbusd`, 64 multiply-adds per instruction.
    Avx512Vnni,
    /// AVX2: `vpmaddwd` on descriptors widened to i16, 16 multiply-adds per instruction.
    Avx2,
    /// Portable scalar loops.
    Scalar,
}

impl Kernel {
    /// The fastest kernel this CPU runs, unless the environment variable
    /// [`KERNEL_ENV`] names another available one (`amx`, `avx512vnni`, `avx2`, `scalar`): the
    /// way to measure, on a CPU with AVX-512, what a CPU with AVX2 only gets. A name that is
    /// unknown or not available here is ignored with a warning. Decided once per process (every
    /// image is prepared for the same kernel, and a bad name is reported once).
    pub fn detect() -> Kernel {
        static DETECTED: std::sync::OnceLock<Kernel> = std::sync::OnceLock::new();
        *DETECTED.get_or_init(Kernel::detect_now)
    }

    fn detect_now() -> Kernel {
        let fastest = [Kernel::Amx, Kernel::Avx512Vnni, Kernel::Avx2]
            .into_iter()
            .find(|k| k.is_available())
            .unwrap_or(Kernel::Scalar);
        let Ok(name) = std::env::var(KERNEL_ENV) else { return fastest };
        match Kernel::from_name(&name) {
            Some(k) if k.is_available() => k,
            Some(k) => {
                tracing::warn!("{KERNEL_ENV}={name}: the {k:?} kernel is not available on this CPU; using {fastest:?}");
                fastest
            }
            None => {
                tracing::warn!(
                    "{KERNEL_ENV}={name}: known kernels are amx, avx512vnni, avx2, scalar; using {fastest:?}"
                );
                fastest
            }
        }
    }

    /// The kernel of a lower-case name (`amx`, `avx512vnni` or `vnni`, `avx2`, `scalar`).
    pub fn from_name(name: &str) -> Option<Kernel> {
        match name.trim().to_ascii_lowercase().as_str() {
            "amx" => Some(Kernel::Amx),
            "avx512vnni" | "vnni" => Some(Kernel::Avx512Vnni),
            "avx2" => Some(Kernel::Avx2),
            "scalar" => Some(Kernel::Scalar),
            _ => None,
        }
    }

    pub fn is_available(self) -> bool {
        match self {
            Kernel::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512Vnni => {
                std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                    && std::arch::is_x86_feature_detected!("avx512vnni")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(target_arch = "x86_64")]
            Kernel::Amx => kernels::amx_available(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }
}

/// `descriptors` must be whole rows of a positive dimension `dim`.
pub(crate) fn check_rows(descriptors: &[u8], dim: usize) -> Result<(), MatchingError> {
    if dim == 0 {
        return Err(MatchingError::ZeroDimension);
    }
    if !descriptors.len().is_multiple_of(dim) {
        return Err(MatchingError::RaggedDescriptors { len: descriptors.len(), dim });
    }
    Ok(())
}

/// Rows are padded to a multiple of this (zero descriptors: dot product 0, never a match).
pub(crate) const ROW_PAD: usize = 64;
/// Descriptor length is padded to a multiple of this with zeros (AMX: a whole tile row).
fn dim_pad(kernel: Kernel) -> usize {
    match kernel {
        Kernel::Amx => 64,
        _ => 4,
    }
}

#[repr(C, align(64))]
#[derive(Clone, Copy)]
pub(crate) struct Align64(pub [u8; 64]);

/// The descriptors of one image in the layouts the matching kernel reads, built once per image
/// and reused for all its pairs: the rows as they are (the query side) and the kernel's packed
/// copy (the database side). Rows and dimension are zero-padded; padding never matches.
#[derive(Clone)]
pub struct PreparedDescriptors {
    pub(crate) kernel: Kernel,
    pub(crate) num: usize,
    pub(crate) dim: usize,
    pub(crate) rows_padded: usize,
    pub(crate) dim_padded: usize,
    /// `rows_padded × dim_padded` u8, row-major.
    pub(crate) raw: Vec<u8>,
    /// Kernel-specific layouts (see `kernels`).
    pub(crate) packed: Vec<Align64>,
    /// VNNI: `128 · Σ_k a_k` per row, the correction of `a·(b − 128)`.
    pub(crate) bias: Vec<i32>,
}

impl std::fmt::Debug for PreparedDescriptors {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PreparedDescriptors")
            .field("kernel", &self.kernel)
            .field("num", &self.num)
            .field("dim", &self.dim)
            .finish_non_exhaustive()
    }
}

impl PreparedDescriptors {
    /// Prepares row-major `descriptors` (`n × dim` bytes) for the fastest kernel of this CPU.
    pub fn new(descriptors: &[u8], dim: usize) -> Result<Self, MatchingError> {
        Self::with_kernel(descriptors, dim, Kernel::detect())
    }

    /// Prepares for a given kernel (benchmarks and tests compare kernels with it).
    pub fn with_kernel(descriptors: &[u8], dim: usize, kernel: Kernel) -> Result<Self, MatchingError> {
        check_rows(descriptors, dim)?;
        if !kernel.is_available() {
            return Err(MatchingError::KernelUnavailable(kernel));
        }
        let num = descriptors.len() / dim;
        Ok(Self::from_rows(descriptors.chunks_exact(dim), num, dim, kernel, true))
    }

    /// Prepares `num` rows of `dim` bytes (shapes and kernel already checked by the caller); the
    /// query-side layouts are built only with `query_side` (a set only ever swept as the
    /// database side, `b`, needs the packed copy alone).
    pub(crate) fn from_rows<'a>(
        rows: impl Iterator<Item = &'a [u8]>,
        num: usize,
        dim: usize,
        kernel: Kernel,
        query_side: bool,
    ) -> Self {
        let rows_padded = num.div_ceil(ROW_PAD) * ROW_PAD;
        let dim_padded = dim.div_ceil(dim_pad(kernel)) * dim_pad(kernel);
        let mut raw = vec![0u8; rows_padded * dim_padded];
        for (dst, src) in raw.chunks_exact_mut(dim_padded).zip(rows).take(num) {
            dst[..dim].copy_from_slice(src);
        }
        let mut prepared = PreparedDescriptors {
            kernel,
            num,
            dim,
            rows_padded,
            dim_padded,
            raw,
            packed: Vec::new(),
            bias: Vec::new(),
        };
        kernels::pack(&mut prepared, query_side);
        prepared
    }

    /// Number of descriptors.
    pub fn len(&self) -> usize {
        self.num
    }

    pub fn is_empty(&self) -> bool {
        self.num == 0
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Descriptor `i` (unpadded).
    pub fn row(&self, i: usize) -> &[u8] {
        &self.raw[i * self.dim_padded..i * self.dim_padded + self.dim]
    }
}

/// Best/second-best per column (database descriptor), as three arrays over the padded columns so
/// SIMD kernels load 16 consecutive columns at once. Indices are `u32` stored as `i32`
/// (`-1` = none).
pub(crate) struct ColumnTop2 {
    pub best: Vec<i32>,
    pub second: Vec<i32>,
    pub index: Vec<i32>,
}

impl ColumnTop2 {
    fn new(n: usize) -> Self {
        Self { best: vec![0; n], second: vec![0; n], index: vec![-1; n] }
    }

    pub fn get(&self, j: usize) -> Top2 {
        Top2 { best: self.best[j], second: self.second[j], index: self.index[j] as u32 }
    }

    fn set(&mut self, j: usize, t: Top2) {
        self.best[j] = t.best;
        self.second[j] = t.second;
        self.index[j] = t.index as i32;
    }

    fn merge(mut self, other: ColumnTop2) -> ColumnTop2 {
        for j in 0..self.best.len() {
            let t = self.get(j).merge(other.get(j));
            self.set(j, t);
        }
        self
    }
}

/// Query rows handled by one rayon task (a multiple of every kernel's row block).
const ROWS_PER_TASK: usize = 256;

/// Matches the descriptors of `a` (queries) against `b`; returns `(index in a, index in b)` in
/// increasing `index in a`. See the module documentation for the exact semantics.
///
/// Both sides should be prepared for the same kernel; if they are not, the scalar kernel runs.
/// Descriptors of different dimensions never match (empty result).
pub fn match_descriptors(
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    options: &SiftMatchingOptions,
) -> Vec<[u32; 2]> {
    if a.dim != b.dim || a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let kernel = if a.kernel == b.kernel { a.kernel } else { Kernel::Scalar };
    let (rows, cols) = best_two(a, b, kernel);
    let (ratio, dist) = (options.max_ratio as f32, options.max_distance as f32);
    let mut out = Vec::new();
    for (i, row) in rows.iter().enumerate().take(a.num) {
        let Some(j) = row.decide(ratio, dist) else { continue };
        if options.cross_check && cols.get(j as usize).decide(ratio, dist) != Some(i as u32) {
            continue;
        }
        out.push([i as u32, j]);
        if out.len() == options.max_num_matches {
            break;
        }
    }
    out
}

/// The fused GEMM + reduction: best two per row of `a` and per column (row of `b`).
fn best_two(a: &PreparedDescriptors, b: &PreparedDescriptors, kernel: Kernel) -> (Vec<Top2>, ColumnTop2) {
    let mut rows = vec![Top2::EMPTY; a.rows_padded];
    let cols = rows
        .par_chunks_mut(ROWS_PER_TASK)
        .enumerate()
        .fold(
            || ColumnTop2::new(b.rows_padded),
            |mut cols, (task, out)| {
                kernels::sweep(kernel, a, b, task * ROWS_PER_TASK, out, &mut cols);
                cols
            },
        )
        .reduce(|| ColumnTop2::new(b.rows_padded), ColumnTop2::merge);
    (rows, cols)
}

#[cfg(test)]
mod tests;
