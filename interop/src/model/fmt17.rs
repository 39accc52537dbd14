//! Number formatting exactly as COLMAP's text writer produces it.
//!
//! COLMAP writes doubles through a `std::ostream` with `precision(17)` and the default
//! float field, which is C's `%.17g` (C11 §7.21.6.1): take the `%.16e` conversion (17
//! significant digits, correctly rounded) with decimal exponent `X`; if `17 > X ≥ −4`
//! print it in fixed notation with `16 − X` decimals, else in scientific notation; in
//! both cases drop trailing zeros of the fraction and a trailing decimal point.
//! The exponent has a sign and at least two digits (`1e-05`, `1.5e+300`).
//! Rust's `{:.16e}` is correctly rounded like glibc's `printf`, so the digits agree.

use std::fmt::Write as _;

/// Appends `v` formatted as C's `%.17g` to `out`.
pub fn push_g17(out: &mut String, v: f64) {
    if !v.is_finite() {
        // glibc spelling; the writers refuse non-finite values before getting here.
        out.push_str(if v.is_nan() {
            if v.is_sign_negative() {
                "-nan"
            } else {
                "nan"
            }
        } else if v < 0.0 {
            "-inf"
        } else {
            "inf"
        });
        return;
    }
    // Fast path: small integers (common: 0, image sizes in params, colors as errors...).
    if v == v.trunc() && v.abs() < 1e15 {
        if v == 0.0 && v.is_sign_negative() {
            out.push_str("-0");
        } else {
            let _ = write!(out, "{}", v as i64);
        }
        return;
    }
    let mut buf = [0u8; 40];
    let sci = {
        let mut w = SliceWriter { buf: &mut buf, len: 0 };
        let _ = write!(w, "{v:.16e}");
        let len = w.len;
        // Safe: the formatter writes ASCII only.
        std::str::from_utf8(&buf[..len]).unwrap_or("0e0")
    };
    // sci = [-]d.dddddddddddddddde<exp>
    let (neg, rest) = match sci.strip_prefix('-') {
        Some(r) => (true, r),
        None => (false, sci),
    };
    let (mant, exp) = rest.split_once('e').unwrap_or((rest, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    let mut digits = [0u8; 17];
    let mut n = 0;
    for b in mant.bytes().filter(u8::is_ascii_digit) {
        if n < 17 {
            digits[n] = b;
            n += 1;
        }
    }
    // Strip trailing zeros from the significant digits (keep at least one).
    let mut sig = n;
    while sig > 1 && digits[sig - 1] == b'0' {
        sig -= 1;
    }
    if neg {
        out.push('-');
    }
    if (-4..17).contains(&exp) {
        if exp >= 0 {
            let int_len = exp as usize + 1; // ≤ 17 = digits.len()
            for (i, &d) in digits.iter().enumerate().take(int_len) {
                out.push(if i < sig { d as char } else { '0' });
            }
            if sig > int_len {
                out.push('.');
                for &d in &digits[int_len..sig] {
                    out.push(d as char);
                }
            }
        } else {
            out.push_str("0.");
            for _ in 0..(-exp - 1) {
                out.push('0');
            }
            for &d in &digits[..sig] {
                out.push(d as char);
            }
        }
    } else {
        out.push(digits[0] as char);
        if sig > 1 {
            out.push('.');
            for &d in &digits[1..sig] {
                out.push(d as char);
            }
        }
        out.push('e');
        out.push(if exp < 0 { '-' } else { '+' });
        let a = exp.unsigned_abs();
        if a < 10 {
            out.push('0');
        }
        let _ = write!(out, "{a}");
    }
}

/// `v` formatted as C's `%.17g`.
pub fn g17(v: f64) -> String {
    let mut s = String::new();
    push_g17(&mut s, v);
    s
}

struct SliceWriter<'a> {
    buf: &'a mut [u8],
    len: usize,
}

impl std::fmt::Write for SliceWriter<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let b = s.as_bytes();
        let end = self.len + b.len();
        if end > self.buf.len() {
            return Err(std::fmt::Error);
        }
        self.buf[self.len..end].copy_from_slice(b);
        self.len = end;
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::excessive_precision)]
mod tests {
    use super::g17;

    #[test]
    fn matches_printf_g17() {
        // Expected strings from Python's '%.17g' % v (glibc-equivalent, correctly rounded).
        let cases: &[(f64, &str)] = &[
            (0.0, "0"),
            (-0.0, "-0"),
            (1.0, "1"),
            (-1.0, "-1"),
            (1379.74, "1379.74"),
            (1382.08, "1382.0799999999999"),
            (0.1, "0.10000000000000001"),
            (0.05, "0.050000000000000003"),
            (0.6, "0.59999999999999998"),
            (1.5, "1.5"),
            (5.0000000000000009, "5.0000000000000009"),
            (2.2204460492503131e-16, "2.2204460492503131e-16"),
            (1e-5, "1.0000000000000001e-05"),
            (1e-4, "0.0001"),
            (0.00012345, "0.00012344999999999999"),
            (1e16, "10000000000000000"),
            (1e17, "1e+17"),
            (123456789012345678.0, "1.2345678901234568e+17"),
            (1e22, "1e+22"),
            (1.7976931348623157e308, "1.7976931348623157e+308"),
            (5e-324, "4.9406564584124654e-324"),
            (2.2250738585072014e-308, "2.2250738585072014e-308"),
            (99999999999999999.0, "1e+17"),
            (0.99999999999999989, "0.99999999999999989"),
            (-3.4804670387709393, "-3.4804670387709393"),
            (123.0, "123"),
            (1e15, "1000000000000000"),
            (1234567890123456.8, "1234567890123456.8"),
            (9007199254740993.0, "9007199254740992"),
            (0.5718831882072738, "0.5718831882072738"),
        ];
        for &(v, want) in cases {
            assert_eq!(g17(v), want, "formatting {v:e}");
        }
        assert_eq!(g17(f64::NAN), "nan");
        assert_eq!(g17(f64::NEG_INFINITY), "-inf");
    }

    #[test]
    fn roundtrips_bits() {
        let mut x = 0x1234_5678_9abc_def0u64;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let v = f64::from_bits(x);
            if !v.is_finite() {
                continue;
            }
            let s = g17(v);
            let back: f64 = s.parse().unwrap();
            assert_eq!(back.to_bits(), v.to_bits(), "{s}");
        }
    }
}
