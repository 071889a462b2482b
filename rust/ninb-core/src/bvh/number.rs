//! Decimal float parsing for the BVH motion block (exact, allocation-free).

const P10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

#[cold]
fn parse_f64_slow(s: &[u8]) -> Option<f64> {
    // Rust's parser reads the same decimal syntax (correctly rounded), plus
    // "nan"/"inf"/"infinity", which callers reject as non-finite.
    std::str::from_utf8(s).ok()?.parse::<f64>().ok()
}

/// Appends the digits at `s[i..]` to `mant` (`ndig` counts the significant
/// ones): the index after them and how many there were, or `None` past 19
/// significant digits (the fast path's limit).
#[inline(always)]
fn digit_run(s: &[u8], mut i: usize, mant: &mut u64, ndig: &mut u32) -> Option<(usize, usize)> {
    let start = i;
    while i < s.len() && s[i].is_ascii_digit() {
        if *ndig >= 19 {
            return None;
        }
        *mant = *mant * 10 + (s[i] - b'0') as u64;
        *ndig += (*mant != 0) as u32;
        i += 1;
    }
    Some((i, i - start))
}

/// The decimal number at the start of `s` and its length in bytes, when it
/// is exact in Clinger's fast path (at most 19 significant digits, a
/// mantissa up to 2^53 and a power of ten within 1e+-22), as BVH writers'
/// 6-digit values are. `None` means "not decided here", not "invalid".
#[inline(always)]
pub(crate) fn fast_prefix(s: &[u8]) -> Option<(f64, usize)> {
    let n = s.len();
    let (neg, mut i) = match s.first() {
        Some(b'-') => (true, 1),
        Some(b'+') => (false, 1),
        _ => (false, 0),
    };
    let mut mant: u64 = 0;
    let mut ndig = 0u32;
    let mut exp: i64 = 0;
    let (end, mut digits) = digit_run(s, i, &mut mant, &mut ndig)?;
    i = end;
    if i < n && s[i] == b'.' {
        let (end, frac) = digit_run(s, i + 1, &mut mant, &mut ndig)?;
        i = end;
        digits += frac;
        exp = -(frac as i64);
    }
    if digits == 0 {
        return None;
    }
    if i < n && (s[i] | 0x20) == b'e' {
        i += 1;
        let eneg = i < n && s[i] == b'-';
        if i < n && (s[i] == b'-' || s[i] == b'+') {
            i += 1;
        }
        let start = i;
        let mut e: i64 = 0;
        while i < n && s[i].is_ascii_digit() {
            if e < 100_000 {
                e = e * 10 + (s[i] - b'0') as i64;
            }
            i += 1;
        }
        if i == start {
            return None;
        }
        exp += if eneg { -e } else { e };
    }
    let v = if mant == 0 {
        0.0
    } else if mant <= (1u64 << 53) && (-22..=22).contains(&exp) {
        let m = mant as f64;
        if exp < 0 {
            m / P10[(-exp) as usize]
        } else {
            m * P10[exp as usize]
        }
    } else {
        return None;
    };
    Some((if neg { -v } else { v }, i))
}

/// Parses a decimal float (`-1.5`, `.5`, `3.`, `1e-05`, `+2E3`). Returns
/// `None` when `s` is not a number; `Some(NaN/inf)` for `nan`/`inf`/overflow,
/// which callers reject. Exact (correctly rounded): [`fast_prefix`], else the
/// standard library's parser.
#[inline]
pub(crate) fn parse_f64(s: &[u8]) -> Option<f64> {
    match fast_prefix(s) {
        Some((v, len)) if len == s.len() => Some(v),
        _ => parse_f64_slow(s),
    }
}
