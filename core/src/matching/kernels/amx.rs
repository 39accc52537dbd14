//! Intel AMX-INT8 kernel (Sapphire Rapids and later).
//!
//! `tdpbuud tmm_c, tmm_a, tmm_b` adds to a 16×16 i32 tile the products of a 16×64 u8 tile (16
//! query rows, 64 dimensions) and a 16×64 u8 tile in VNNI layout (16 groups of 4 dimensions ×
//! 16 database descriptors): 16·16·64 multiply-adds per instruction, unsigned × unsigned, so the
//! dot products are exact without any correction. The database layout is the VNNI one with the
//! bytes unshifted; the dimension is padded to a multiple of 64.
//!
//! Block: 32 query rows × 2 tiles of 16 descriptors in `tmm0..tmm3`, query tiles in `tmm4`/`tmm5`,
//! database tiles in `tmm6`/`tmm7`. After each block the accumulators are stored to a 4 KiB
//! buffer and folded into the best-two trackers with AVX-512 (`filter512`).
//!
//! The AMX instructions are not exposed as stable intrinsics, so they are written with `asm!`.
//! Linux requires a process to ask for the tile state first (`arch_prctl(ARCH_REQ_XCOMP_PERM,
//! XFEATURE_XTILEDATA)`); [`available`] does that once and reports failure, in which case the
//! VNNI kernel is used.

use std::arch::asm;
use std::arch::x86_64::*;
use std::sync::OnceLock;

use super::super::top2::Top2;
use super::super::{Align64, ColumnTop2, PreparedDescriptors};
use super::filter512::{fold, ColumnLanes};

const LANES: usize = 16;
/// Database tiles (of 16 descriptors) per block.
const C: usize = 2;
/// Query rows per block (two tiles of 16).
const R: usize = 32;
/// Dimensions per tile row.
pub(crate) const K_TILE: usize = 64;

/// Whether the CPU has AMX-TILE and AMX-INT8 and the kernel granted this process the tile state.
pub(crate) fn available() -> bool {
    static GRANTED: OnceLock<bool> = OnceLock::new();
    *GRANTED.get_or_init(|| {
        // CPUID.(EAX=7, ECX=0):EDX bit 24 = AMX-TILE, bit 25 = AMX-INT8.
        let leaf7 = __cpuid_count(7, 0);
        let has_amx = leaf7.edx & (1 << 24) != 0 && leaf7.edx & (1 << 25) != 0;
        let has_avx512 =
            std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw");
        has_amx && has_avx512 && request_tile_permission()
    })
}

#[cfg(target_os = "linux")]
fn request_tile_permission() -> bool {
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // SAFETY: a plain Linux system call; it only changes which XSAVE features this process may use.
    unsafe {
        asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

#[cfg(not(target_os = "linux"))]
fn request_tile_permission() -> bool {
    false
}

pub(super) fn pack(p: &mut PreparedDescriptors) {
    let k4 = p.dim_padded / 4;
    let tiles = p.rows_padded / LANES;
    let mut packed = vec![Align64([0; 64]); tiles * k4];
    let words = super::packed_words(&mut packed);
    for (r, row) in p.raw.chunks_exact(p.dim_padded).enumerate() {
        let (t, c) = (r / LANES, r % LANES);
        for g in 0..k4 {
            words[(t * k4 + g) * LANES + c] = super::word(row, g);
        }
    }
    p.packed = packed;
}

/// Palette 1, eight tiles of 16 rows × 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

impl TileConfig {
    fn all_16x64() -> Self {
        let mut cfg = [0u8; 64];
        cfg[0] = 1;
        for t in 0..8 {
            cfg[16 + 2 * t..18 + 2 * t].copy_from_slice(&(K_TILE as u16).to_le_bytes());
            cfg[48 + t] = 16;
        }
        TileConfig(cfg)
    }
}

#[repr(C, align(64))]
struct Accumulators([[[i32; LANES]; R]; C]);

/// # Safety
/// [`available`] must have returned true, and `a`, `b` must be packed by [`pack`].
#[target_feature(enable = "avx512f,avx512bw")]
pub(super) unsafe fn sweep(
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    row_begin: usize,
    out: &mut [Top2],
    cols: &mut ColumnTop2,
) {
    debug_assert!(
        out.len().is_multiple_of(R) && b.rows_padded.is_multiple_of(LANES * C) && a.dim_padded.is_multiple_of(K_TILE)
    );
    let k4 = b.dim_padded / 4;
    let chunks = a.dim_padded / K_TILE;
    let tiles = b.rows_padded / LANES;
    let a_stride = a.dim_padded;
    let b_stride = 64usize;
    let acc_stride = 64usize;
    let bp = b.packed.as_ptr() as *const u8;
    let cb = cols.best.as_mut_ptr();
    let cs = cols.second.as_mut_ptr();
    let ci = cols.index.as_mut_ptr();
    let cfg = TileConfig::all_16x64();
    let mut acc = Accumulators([[[0; LANES]; R]; C]);
    asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack, readonly));
    // Column blocks outside, query row groups inside: the block's database tiles (4 KiB for
    // SIFT) stay in L1 while all rows of the task pass over them. `out` holds the row trackers.
    // Block: 2 query tiles (tmm4, tmm5) × 2 database tiles (tmm6, tmm7) into tmm0..tmm3, so
    // the four `tdpbuud` of a chunk share their operands and do not wait on tile reloads.
    let tile_bytes = k4 * 64;
    for t0 in (0..tiles).step_by(C) {
        let col0 = t0 * LANES;
        let mut lanes: [ColumnLanes; C] = std::array::from_fn(|c| {
            let j = col0 + c * LANES;
            ColumnLanes::load(cb.add(j), cs.add(j), ci.add(j))
        });
        // Software pipeline: the tile products of row group `g` are issued before the vector
        // code folds the stored products of group `g − 1`, so the TMUL unit and the vector
        // units work at the same time.
        let groups = out.len() / R;
        for g in 0..=groups {
            if g < groups {
                let a_block = a.raw.as_ptr().add((row_begin + g * R) * a_stride);
                asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack, nomem));
                for h in 0..chunks {
                    let b0 = bp.add((t0 * k4 + h * 16) * 64);
                    let a0 = a_block.add(h * K_TILE);
                    asm!(
                        "tileloadd tmm4, [{a0} + {sa}*1]",
                        "tileloadd tmm6, [{b0} + {sb}*1]",
                        "tileloadd tmm5, [{a1} + {sa}*1]",
                        "tileloadd tmm7, [{b1} + {sb}*1]",
                        "tdpbuud tmm0, tmm4, tmm6",
                        "tdpbuud tmm1, tmm4, tmm7",
                        "tdpbuud tmm2, tmm5, tmm6",
                        "tdpbuud tmm3, tmm5, tmm7",
                        a0 = in(reg) a0,
                        a1 = in(reg) a0.add(16 * a_stride),
                        sa = in(reg) a_stride,
                        b0 = in(reg) b0,
                        b1 = in(reg) b0.add(tile_bytes),
                        sb = in(reg) b_stride,
                        options(nostack, readonly),
                    );
                }
            }
            if g > 0 {
                let rg = (g - 1) * R;
                let r0 = row_begin + rg;
                for r in 0..R {
                    let top = &mut out[rg + r];
                    let mut row_second = _mm512_set1_epi32(top.second);
                    for c in 0..C {
                        let d = _mm512_load_si512(acc.0[c][r].as_ptr() as *const __m512i);
                        let j = (col0 + c * LANES) as u32;
                        fold(d, (r0 + r) as u32, top, &mut row_second, j, &mut lanes[c]);
                    }
                }
            }
            if g < groups {
                let accp = acc.0.as_mut_ptr() as *mut u8;
                // Buffer layout [column tile][query row 0..32][lane]: tmm0/tmm2 are rows 0-15 and
                // 16-31 of database tile 0, tmm1/tmm3 of tile 1.
                asm!(
                    "tilestored [{p0} + {s}*1], tmm0",
                    "tilestored [{p2} + {s}*1], tmm2",
                    "tilestored [{p1} + {s}*1], tmm1",
                    "tilestored [{p3} + {s}*1], tmm3",
                    p0 = in(reg) accp,
                    p2 = in(reg) accp.add(1024),
                    p1 = in(reg) accp.add(2048),
                    p3 = in(reg) accp.add(3072),
                    s = in(reg) acc_stride,
                    options(nostack),
                );
            }
        }
        for (c, l) in lanes.iter().enumerate() {
            let j = col0 + c * LANES;
            l.store(cb.add(j), cs.add(j), ci.add(j));
        }
    }
    asm!("tilerelease", options(nostack, nomem));
}
