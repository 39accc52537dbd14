//! VLFeat's fast approximations (`vl/mathop.h`, `vl/sift.c`), reproduced operation by operation
//! (same precision, same order) so that orientations and descriptors agree with COLMAP's CPU SIFT.
//!
//! - [`fast_atan2`]: `vl_fast_atan2_f`, the cubic fit `atan((1-r)/(1+r)) ≈ π/4 - 0.9675 r + 0.1821 r³`
//!   (max. error 0.0061 rad).
//! - [`fast_sqrt`]: `vl_fast_sqrt_f = x · rsqrt(x)` with the `0x5f3759df` initial guess and two Newton
//!   steps; 0 below 1e-8.
//! - [`mod_2pi`]: `vl_mod_2pi_f`, wrapping into `[0, 2π]` by repeated subtraction/addition.
//! - [`fast_expn`]: `fast_expn` of `sift.c`, `exp(-x)` by linear interpolation in a 257-entry table on
//!   `[0, 25]` (0 beyond).

use std::f64::consts::PI;

/// `VL_EPSILON_F`.
pub(crate) const EPSILON_F: f32 = 1.192_092_9e-7;
/// `(float)(2 * VL_PI)`.
pub(crate) const TWO_PI_F: f32 = (2.0 * PI) as f32;

/// `vl_fast_atan2_f(y, x)`.
#[inline(always)]
pub(crate) fn fast_atan2(y: f32, x: f32) -> f32 {
    const C3: f32 = 0.1821;
    const C1: f32 = 0.9675;
    let abs_y = y.abs() + EPSILON_F;
    // Both branches are evaluated so that the loop over a row vectorizes.
    let r_pos = (x - abs_y) / (x + abs_y);
    let r_neg = (x + abs_y) / (abs_y - x);
    let (r, base) = if x >= 0.0 { (r_pos, (PI / 4.0) as f32) } else { (r_neg, (3.0 * PI / 4.0) as f32) };
    let angle = base + (C3 * r * r - C1) * r;
    if y < 0.0 {
        -angle
    } else {
        angle
    }
}

/// `vl_fast_resqrt_f`: inverse square root, magic-number guess and two Newton steps.
#[inline(always)]
fn fast_resqrt(x: f32) -> f32 {
    let xhalf = 0.5f32 * x;
    let i = 0x5f37_59df_i32.wrapping_sub((x.to_bits() as i32) >> 1);
    let mut u = f32::from_bits(i as u32);
    u *= 1.5f32 - xhalf * u * u;
    u *= 1.5f32 - xhalf * u * u;
    u
}

/// `vl_fast_sqrt_f`.
#[inline(always)]
pub(crate) fn fast_sqrt(x: f32) -> f32 {
    if (x as f64) < 1e-8 {
        0.0
    } else {
        x * fast_resqrt(x)
    }
}

/// `vl_mod_2pi_f` (the descriptor inlines it as two selects; kept as the reference).
#[cfg(test)]
#[inline(always)]
pub(crate) fn mod_2pi(mut x: f32) -> f32 {
    while x > TWO_PI_F {
        x -= TWO_PI_F;
    }
    while x < 0.0 {
        x += TWO_PI_F;
    }
    x
}

/// The gradient angle as VLFeat's `update_gradient` stores it:
/// `vl_mod_2pi_f(vl_fast_atan2_f(gy, gx) + 2π)` where the sum is taken in double precision.
/// `fast_atan2` lies in `[-π-ε, π+ε]`, so one conditional subtraction is the whole `while` loop.
#[inline(always)]
pub(crate) fn gradient_angle(gy: f32, gx: f32) -> f32 {
    let a = (fast_atan2(gy, gx) as f64 + 2.0 * PI) as f32;
    if a > TWO_PI_F {
        a - TWO_PI_F
    } else {
        a
    }
}

const EXPN_SZ: usize = 256;
const EXPN_MAX: f64 = 25.0;

/// The `fast_expn` table: `exp(-k · 25/256)`, `k = 0..=256`.
pub(crate) struct ExpnTable {
    /// One extra copy of the last entry so that `i + 1` never needs a bound check.
    tab: [f64; EXPN_SZ + 2],
}

impl ExpnTable {
    pub(crate) fn new() -> Self {
        let mut tab = [0.0; EXPN_SZ + 2];
        for (k, t) in tab.iter_mut().enumerate().take(EXPN_SZ + 1) {
            *t = (-(k as f64) * (EXPN_MAX / EXPN_SZ as f64)).exp();
        }
        tab[EXPN_SZ + 1] = tab[EXPN_SZ];
        Self { tab }
    }

    /// The table (`EXPN_SZ + 2` entries, the last one duplicated).
    #[inline(always)]
    pub(crate) fn table(&self) -> &[f64] {
        &self.tab
    }

    /// `fast_expn(x)` ≈ `exp(-x)` for `x ≥ 0`.
    #[inline(always)]
    pub(crate) fn expn(&self, x: f64) -> f64 {
        if x > EXPN_MAX {
            return 0.0;
        }
        let x = x * (EXPN_SZ as f64 / EXPN_MAX);
        let i = x as usize; // x >= 0: truncation is the floor
        let r = x - i as f64;
        let a = self.tab[i];
        // x == EXPN_MAX gives i == EXPN_SZ with r == 0 (VLFeat reads the entry past the table there).
        let b = self.tab[i + 1];
        a + r * (b - a)
    }

    /// `fast_expn(x)` for `x` in `[0, 25]` without the range branch (arguments outside are clamped
    /// into the table, callers discard those results).
    #[inline(always)]
    pub(crate) fn expn_in_range(&self, x: f64) -> f64 {
        let x = x * (EXPN_SZ as f64 / EXPN_MAX);
        // SAFETY: the clamped value is finite and within [0, 256].
        let i = unsafe { x.clamp(0.0, EXPN_SZ as f64).to_int_unchecked::<i32>() } as usize;
        let r = x - i as f64;
        let a = self.tab[i];
        let b = self.tab[i + 1];
        a + r * (b - a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_is_within_its_documented_error() {
        for i in 0..360 {
            let t = (i as f64 + 0.37) * PI / 180.0;
            let (y, x) = (t.sin() as f32, t.cos() as f32);
            let a = fast_atan2(y, x) as f64;
            let d = (a - y.atan2(x) as f64).abs();
            assert!(d < 0.0062, "angle {t}: {a} vs {}", (y as f64).atan2(x as f64));
        }
    }

    #[test]
    fn gradient_angle_lies_in_zero_two_pi() {
        for &(y, x) in &[(0.0f32, 1.0f32), (0.0, -1.0), (-1e-9, -1.0), (1.0, 0.0), (-1.0, 0.0), (-0.3, 0.7)] {
            let a = gradient_angle(y, x);
            assert!((0.0..=TWO_PI_F).contains(&a), "{y} {x} -> {a}");
        }
    }

    #[test]
    fn fast_sqrt_and_expn_are_close_to_exact() {
        for &x in &[1e-6f32, 0.01, 0.5, 1.0, 7.0, 123.0] {
            assert!((fast_sqrt(x) - x.sqrt()).abs() <= 1e-5 * x.sqrt());
        }
        assert_eq!(fast_sqrt(1e-9), 0.0);
        let t = ExpnTable::new();
        for &x in &[0.0, 0.1, 1.0, 3.3, 24.9, 25.0] {
            assert!((t.expn(x) - (-x).exp()).abs() < 2e-3, "{x}");
        }
        assert_eq!(t.expn(25.1), 0.0);
    }
}
