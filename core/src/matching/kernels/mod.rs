//! The fused dot-product + best-two kernels and the packed layouts they read.
//!
//! Every kernel computes, for query rows `row_begin .. row_begin + out.len()` of `a` against all
//! (padded) rows of `b`, the [`Top2`] of each query row (written to `out`) and folds the same dot
//! products into the per-column [`ColumnTop2`] (rows must arrive in increasing order per
//! accumulator, which the caller guarantees).

// Register blocks are indexed by row and tile on purpose: the loops are fully unrolled.
#![allow(clippy::needless_range_loop)]

#[cfg(target_arch = "x86_64")]
mod amx;
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod filter512;
mod scalar;
#[cfg(target_arch = "x86_64")]
mod vnni;

use super::top2::Top2;
use super::{ColumnTop2, Kernel, PreparedDescriptors};

#[cfg(target_arch = "x86_64")]
pub(crate) fn amx_available() -> bool {
    amx::available()
}

/// The 32-bit words of a packed layout (x86 only: little-endian, and `Align64` is 64-byte
/// aligned, so the view is aligned).
#[cfg(target_arch = "x86_64")]
fn packed_words(packed: &mut [super::Align64]) -> &mut [u32] {
    // SAFETY: `Align64` is `repr(C, align(64))` around `[u8; 64]`: 16 properly aligned u32s,
    // every bit pattern valid; the view borrows `packed` mutably for its lifetime.
    unsafe { std::slice::from_raw_parts_mut(packed.as_mut_ptr() as *mut u32, packed.len() * 16) }
}

/// Bytes `4g .. 4g + 4` of `row` as one little-endian word.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn word(row: &[u8], g: usize) -> u32 {
    u32::from_le_bytes([row[4 * g], row[4 * g + 1], row[4 * g + 2], row[4 * g + 3]])
}

/// Builds the database-side layout of `p.kernel` from `p.raw`, and with `query_side` the
/// query-side one too.
pub(crate) fn pack(p: &mut PreparedDescriptors, query_side: bool) {
    match p.kernel {
        Kernel::Scalar => {}
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512Vnni => vnni::pack(p, query_side),
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => avx2::pack(p, query_side),
        #[cfg(target_arch = "x86_64")]
        Kernel::Amx => amx::pack(p),
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("non-x86 kernels are never available"),
    }
}

pub(crate) fn sweep(
    kernel: Kernel,
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    row_begin: usize,
    out: &mut [Top2],
    cols: &mut ColumnTop2,
) {
    debug_assert!(a.dim_padded == b.dim_padded && row_begin + out.len() <= a.rows_padded);
    match kernel {
        Kernel::Scalar => scalar::sweep(a, b, row_begin, out, cols),
        // SAFETY: a PreparedDescriptors of this kernel exists only if the CPU supports it
        // (checked in `with_kernel`), and both sides were packed for it.
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512Vnni => unsafe { vnni::sweep(a, b, row_begin, out, cols) },
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe { avx2::sweep(a, b, row_begin, out, cols) },
        #[cfg(target_arch = "x86_64")]
        Kernel::Amx => unsafe { amx::sweep(a, b, row_begin, out, cols) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("non-x86 kernels are never available"),
    }
}
