//! Numbers as fixed-point decimal text, fast: the text of `format!("{x:.d$}")`, byte for
//! byte, for the outputs written once a sample (`truth.tum`, `estimate.tum`, `nav.csv`).
//! The standard library formats a float at a given precision exactly (Grisu, then Dragon4
//! with big integers when Grisu cannot decide), which profiled at 3 % of an `open_sky`
//! run. Here the exact value `m 2^e` is scaled by `10^d` in 128-bit integers and rounded
//! half to even, as the standard library rounds, and its digits written out; what does
//! not fit (more than [`MAX_DECIMALS`] decimals, magnitudes from 2^53 or whose scaled value
//! passes 2^64, non-finite values) goes to the standard library. A test compares the two over a million values, ties included.

use std::fmt::Write as _;

/// The most decimals formatted here.
pub const MAX_DECIMALS: usize = 9;

/// Appends `x` with `decimals` digits after the point, as `{x:.decimals$}` writes it.
pub fn push(out: &mut String, x: f64, decimals: usize) {
    let a = x.abs();
    if decimals > MAX_DECIMALS || !(a < 9_007_199_254_740_992.0) {
        let _ = write!(out, "{x:.decimals$}");
        return;
    }
    let bits = a.to_bits();
    let biased = (bits >> 52) as i32;
    let fraction = bits & ((1 << 52) - 1);
    let (m, e) = if biased == 0 { (fraction, -1074) } else { (fraction | (1 << 52), biased - 1075) };
    let scaled = u128::from(m) * 10u128.pow(decimals as u32);
    // round_half_even(m 2^e 10^d): below 2^53 10^9 < 2^83, so it fits.
    let n = if e >= 0 {
        scaled << e
    } else if e <= -127 {
        // Below 2^83 / 2^127: less than half a unit, and never exactly half.
        0
    } else {
        let k = -e as u32;
        let q = scaled >> k;
        let rest = scaled & ((1u128 << k) - 1);
        let half = 1u128 << (k - 1);
        if rest > half || (rest == half && q & 1 == 1) { q + 1 } else { q }
    };
    let Ok(mut n) = u64::try_from(n) else {
        let _ = write!(out, "{x:.decimals$}");
        return;
    };
    // The digits from the last, the point after `decimals` of them, and at least one
    // before it.
    let mut buf = [0u8; 24];
    let mut at = buf.len();
    let mut written = 0;
    loop {
        if written == decimals && decimals > 0 {
            at -= 1;
            buf[at] = b'.';
        }
        at -= 1;
        buf[at] = b'0' + (n % 10) as u8;
        n /= 10;
        written += 1;
        if n == 0 && written > decimals {
            break;
        }
    }
    if x.is_sign_negative() {
        out.push('-');
    }
    out.push_str(std::str::from_utf8(&buf[at..]).unwrap_or_default());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn same(x: f64, d: usize) {
        let mut ours = String::new();
        push(&mut ours, x, d);
        assert_eq!(ours, format!("{x:.d$}"), "{x:e} to {d} decimals");
    }

    /// Random magnitudes from 1e-12 to 1e16 and both signs, at every precision, and the
    /// hard cases: exact ties (odd multiples of 2^-k), integers, zeros, the smallest
    /// subnormal, 2^53 and above, and non-finite values.
    #[test]
    fn the_text_is_the_standard_librarys() {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        for _ in 0..1_000_000 {
            let r = next();
            let mag = 10f64.powf((r % 28_000) as f64 / 1000.0 - 12.0);
            let x = mag * (1.0 + (next() % 1_000_003) as f64 / 1_000_003.0);
            let x = if r & (1 << 40) != 0 { -x } else { x };
            same(x, (r >> 20) as usize % (MAX_DECIMALS + 1));
        }
        for k in 1..40 {
            for odd in [1u64, 3, 5, 7, 9, 11, 25, 12_345, 99_999] {
                for d in 0..=MAX_DECIMALS {
                    let x = odd as f64 / 2f64.powi(k);
                    same(x, d);
                    same(-x, d);
                    same(x + 1.0, d);
                }
            }
        }
        let edges = [0.0, -0.0, 5e-324, -5e-324, 1.0, 2.5, -2.5, 0.5, 1.5, 9_007_199_254_740_992.0, 1e300, -1e-300];
        for x in edges.into_iter().chain([f64::NAN, f64::INFINITY, f64::NEG_INFINITY]) {
            for d in 0..=MAX_DECIMALS + 2 {
                same(x, d);
            }
        }
    }
}
