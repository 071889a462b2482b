//! Decimal float parsing for the BVH motion block (exact, allocation-free).

const P10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

#[cold]
fn parse_f64_slow(s: &[u8]) -> Option<f64> {
    // Only ASCII reaches here (the caller checked the syntax or we reject).
    std::str::from_utf8(s).ok()?.parse::<f64>().ok()
}

/// Parses a decimal float (`-1.5`, `.5`, `3.`, `1e-05`, `+2E3`). Returns
/// `None` when `s` is not a number; `Some(NaN/inf)` for `nan`/`inf`/overflow,
/// which callers reject. Exact (correctly rounded): Clinger's fast path, else
/// the standard library's parser.
#[inline]
pub(crate) fn parse_f64(s: &[u8]) -> Option<f64> {
    let n = s.len();
    let mut i = 0;
    let mut neg = false;
    if i < n && (s[i] == b'-' || s[i] == b'+') {
        neg = s[i] == b'-';
        i += 1;
    }
    let mut mant: u64 = 0;
    let mut ndig = 0u32;
    let mut exp: i64 = 0;
    let mut any = false;
    let mut slow = false;
    while i < n && s[i].is_ascii_digit() {
        any = true;
        if ndig < 19 {
            mant = mant * 10 + (s[i] - b'0') as u64;
            if mant != 0 {
                ndig += 1;
            }
        } else {
            slow = true;
        }
        i += 1;
    }
    if i < n && s[i] == b'.' {
        i += 1;
        while i < n && s[i].is_ascii_digit() {
            any = true;
            if ndig < 19 {
                mant = mant * 10 + (s[i] - b'0') as u64;
                if mant != 0 {
                    ndig += 1;
                }
                exp -= 1;
            } else {
                slow = true;
            }
            i += 1;
        }
    }
    if !any {
        // "nan", "inf", "infinity" parse to non-finite values: report them as such.
        let v = parse_f64_slow(s)?;
        return if v.is_finite() { None } else { Some(v) };
    }
    if i < n && (s[i] == b'e' || s[i] == b'E') {
        i += 1;
        let mut eneg = false;
        if i < n && (s[i] == b'-' || s[i] == b'+') {
            eneg = s[i] == b'-';
            i += 1;
        }
        let mut e: i64 = 0;
        let mut edig = false;
        while i < n && s[i].is_ascii_digit() {
            edig = true;
            if e < 100_000 {
                e = e * 10 + (s[i] - b'0') as i64;
            }
            i += 1;
        }
        if !edig {
            return None;
        }
        exp += if eneg { -e } else { e };
    }
    if i != n {
        return None;
    }
    if slow {
        return parse_f64_slow(s);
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
        return parse_f64_slow(s);
    };
    Some(if neg { -v } else { v })
}
