//! Foot skating, four samples at a time (AVX2, x86_64 only).
//!
//! The per-sample kernel (`skate_sample`) spends its time on scalar gathers,
//! f64 square roots / divisions of one line at a time and the serial running
//! sum of the window. Here the four lanes of an f64x4 are four *samples*:
//! every step (speed, contact, window sum, all/any, count) is then one vector
//! operation for four lines, with no shuffles, and the running-sum chains of
//! four samples overlap. Each lane does exactly the scalar operations of
//! `skate_sample`, in the same order, so the ratios are the same bits; the
//! two comparisons that need a division or a square root are replaced by
//! exact thresholds on their monotonic inputs ([`Thresholds`]).
//!
//! Gathering: frame `f` of foot `k` of the four samples is four rows of 3
//! values (a masked 4-wide load each, the 4th value masked off), transposed
//! into x, y, z vectors (and widened to f64 for float32 input).

use std::arch::x86_64::*;

use super::{prefetch, SkateParams, PREFETCH_FRAMES};

/// Loads xyz of one joint from four rows into three f64x4 (lane = row).
pub(crate) trait Rows4: Copy + 'static {
    /// With `masked`, the 4th value of each row is not read; else it must
    /// be readable too.
    ///
    /// # Safety
    /// `p.add(o)..p.add(o + 3)` (`o + 4` unless `masked`) must be readable
    /// for each `o` in `offs`; the CPU must support AVX2.
    unsafe fn load4(p: *const Self, offs: &[usize; 4], masked: bool) -> [__m256d; 3];
}

impl Rows4 for f32 {
    #[inline(always)]
    unsafe fn load4(p: *const f32, offs: &[usize; 4], masked: bool) -> [__m256d; 3] {
        let ld = |o: usize| {
            if masked {
                _mm_maskload_ps(p.add(o), _mm_setr_epi32(-1, -1, -1, 0))
            } else {
                _mm_loadu_ps(p.add(o))
            }
        };
        let (r0, r1, r2, r3) = (ld(offs[0]), ld(offs[1]), ld(offs[2]), ld(offs[3]));
        let t0 = _mm_unpacklo_ps(r0, r1); // x0 x1 y0 y1
        let t1 = _mm_unpacklo_ps(r2, r3); // x2 x3 y2 y3
        let t2 = _mm_unpackhi_ps(r0, r1); // z0 z1 . .
        let t3 = _mm_unpackhi_ps(r2, r3); // z2 z3 . .
        let x = _mm_movelh_ps(t0, t1);
        let y = _mm_movehl_ps(t1, t0);
        let z = _mm_movelh_ps(t2, t3);
        [_mm256_cvtps_pd(x), _mm256_cvtps_pd(y), _mm256_cvtps_pd(z)]
    }
}

impl Rows4 for f64 {
    #[inline(always)]
    unsafe fn load4(p: *const f64, offs: &[usize; 4], masked: bool) -> [__m256d; 3] {
        let ld = |o: usize| {
            if masked {
                _mm256_maskload_pd(p.add(o), _mm256_setr_epi64x(-1, -1, -1, 0))
            } else {
                _mm256_loadu_pd(p.add(o))
            }
        };
        let (r0, r1, r2, r3) = (ld(offs[0]), ld(offs[1]), ld(offs[2]), ld(offs[3]));
        let t0 = _mm256_unpacklo_pd(r0, r1); // x0 x1 z0 z1
        let t1 = _mm256_unpackhi_pd(r0, r1); // y0 y1 . .
        let t2 = _mm256_unpacklo_pd(r2, r3); // x2 x3 z2 z3
        let t3 = _mm256_unpackhi_pd(r2, r3); // y2 y3 . .
        let x = _mm256_permute2f128_pd::<0x20>(t0, t2);
        let z = _mm256_permute2f128_pd::<0x31>(t0, t2);
        let y = _mm256_permute2f128_pd::<0x20>(t1, t3);
        [x, y, z]
    }
}

/// `x` as a u64 whose order is the order of the (non-NaN) f64 values.
fn key(x: f64) -> u64 {
    let u = x.to_bits();
    if u >> 63 == 1 {
        !u
    } else {
        u | (1 << 63)
    }
}

fn unkey(k: u64) -> f64 {
    f64::from_bits(if k >> 63 == 1 { k & !(1 << 63) } else { !k })
}

/// The smallest f64 `x` with `pred(x)`, for `pred` monotonic (false, then
/// true) over the f64 values from -inf to +inf; NaN when `pred` never holds
/// (every comparison `y >= NaN` is then false, as `pred(y)` is).
pub(crate) fn threshold(pred: impl Fn(f64) -> bool) -> f64 {
    let (mut lo, mut hi) = (key(f64::NEG_INFINITY), key(f64::INFINITY));
    if pred(f64::NEG_INFINITY) {
        return f64::NEG_INFINITY;
    }
    if !pred(f64::INFINITY) {
        return f64::NAN;
    }
    // invariant: !pred(unkey(lo)), pred(unkey(hi))
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if pred(unkey(mid)) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    unkey(hi)
}

/// Exact replacements of the kernel's comparisons that need a square root or
/// a division (both sides round the same correctly-rounded operations, and
/// each is monotonic in its input, so the set where it holds starts at one
/// f64 value).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Thresholds {
    /// `sqrt(q) * fps > V`  <=>  `q >= q_fast` (used without a window, where
    /// the speeds themselves are not needed).
    pub q_fast: f64,
    /// `s / w > V`  <=>  `s >= s_fast` (the window mean of scipy).
    pub s_fast: f64,
}

impl Thresholds {
    pub(crate) fn new(p: &SkateParams) -> Thresholds {
        let (fps, v) = (p.fps, p.velocity_threshold);
        let wf = p.avg_window.unwrap_or(1) as f64;
        let vf = v / fps;
        Thresholds {
            q_fast: threshold_near(|q| q.sqrt() * fps > v, vf * vf),
            s_fast: threshold_near(|s| s / wf > v, v * wf),
        }
    }
}

/// [`threshold`], starting from a guess within a few ulps of the answer
/// (a handful of evaluations instead of 64); falls back to the bisection
/// when the guess is not finite and positive or too far off.
pub(crate) fn threshold_near(pred: impl Fn(f64) -> bool, guess: f64) -> f64 {
    if guess.is_finite() && guess > 0.0 {
        let mut k = key(guess);
        for _ in 0..64 {
            let (x, below) = (unkey(k), unkey(k - 1));
            match (pred(below), pred(x)) {
                (false, true) => return x,
                (true, _) => k -= 1,
                (false, false) => k += 1,
            }
        }
    }
    threshold(pred)
}

/// Per-worker scratch: the padded speed line, flags and the all/any
/// accumulator of the feet, one f64x4 (four samples) per frame.
pub(crate) struct Scratch4 {
    v: Vec<__m256d>,
    flags: Vec<__m256d>,
    acc: Vec<__m256d>,
}

impl Scratch4 {
    pub(crate) fn new(t: usize, w: usize) -> Self {
        let m = t - 1;
        // SAFETY: plain zero vectors (AVX is implied by the caller's AVX2 check)
        let z = unsafe { _mm256_setzero_pd() };
        Scratch4 { v: vec![z; m + w - 1], flags: vec![z; m], acc: vec![z; m] }
    }
}

/// Skating ratios of the four samples whose first values are at `base`
/// (offsets into `pos`; `A, B, H` the two horizontal axes and the up axis,
/// `WINDOW` = `p.avg_window.is_some()`); returns the ratios and "the foot values were
/// finite" (when false the caller redoes these samples one at a time: the
/// check is a sum, which finite f64 input can also overflow).
///
/// One pass per foot over the frames: speed, contact and flags of frame
/// `f`, and the window sum / all-any / count of frame `f - lag` (the window
/// ends `lag = w - 1 - w / 2` frames after its centre), then the last `lag`
/// frames against the zero padding.
///
/// # Safety
/// Each sample `base[l]..base[l] + t * fs` must lie in `pos`, every foot
/// `< fs / 3`; the CPU must support AVX2.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn skate4<T: Rows4, const A: usize, const B: usize, const H: usize, const WINDOW: bool>(
    pos: &[T],
    base: [usize; 4],
    t: usize,
    fs: usize,
    feet: &[usize],
    p: &SkateParams,
    th: &Thresholds,
    sc: &mut Scratch4,
) -> ([f64; 4], bool) {
    let m = t - 1;
    let window = WINDOW;
    assert_eq!(WINDOW, p.avg_window.is_some());
    let w = p.avg_window.unwrap_or(1);
    let left = if window { w / 2 } else { 0 };
    let lag = w - 1 - left;
    assert!(base.iter().all(|&b| b + t * fs <= pos.len()) && feet.iter().all(|&f| f * 3 + 3 <= fs));
    assert!(sc.v.len() == m + w - 1 && sc.flags.len() == m && sc.acc.len() == m && A < 3 && B < 3 && H < 3);
    let ptr = pos.as_ptr();
    let hthr = _mm256_set1_pd(p.height_threshold);
    let vthr = _mm256_set1_pd(p.velocity_threshold);
    let fps = _mm256_set1_pd(p.fps);
    let q_fast = _mm256_set1_pd(th.q_fast);
    let s_fast = _mm256_set1_pd(th.s_fast);
    let zero = _mm256_setzero_pd();
    let mut chk = zero;
    let span = feet.iter().map(|&f| f * 3 + 2).max().unwrap_or(0).saturating_sub(feet[0] * 3);
    // 4-wide row loads read one value past the joint: mask only when that
    // could pass the end of `pos` (the last rows of the array)
    let masked = base.iter().max().copied().unwrap_or(0) + (t - 1) * fs + feet.iter().max().copied().unwrap_or(0) * 3 + 4 > pos.len();
    let (vline, flags, acc) = (sc.v.as_mut_ptr(), sc.flags.as_mut_ptr(), sc.acc.as_mut_ptr());
    // zero padding of the speed line (the middle is written below)
    for k in (0..left).chain(left + m..m + w - 1) {
        *vline.add(k) = zero;
    }
    // all / any over the feet: acc starts at all-ones / zeros, then and / or
    let all = _mm256_castsi256_pd(_mm256_set1_epi64x(if p.all_feet { -1 } else { 0 }));
    for g in 0..m {
        *acc.add(g) = all;
    }
    for &foot in feet {
        // window sum s of frame g (scipy's running sum, as window_sums, in
        // every lane), its flag, the all/any over the feet
        let mut s = zero;
        let mut emit = |g: usize| {
            let mut sk = *flags.add(g);
            if window {
                if g == 0 {
                    for q in 0..w {
                        s = _mm256_add_pd(s, *vline.add(q));
                    }
                } else {
                    s = _mm256_add_pd(s, _mm256_sub_pd(*vline.add(g + w - 1), *vline.add(g - 1)));
                }
                sk = _mm256_and_pd(sk, _mm256_cmp_pd::<_CMP_GE_OQ>(s, s_fast));
            }
            let a = acc.add(g);
            *a = _mm256_blendv_pd(_mm256_or_pd(*a, sk), _mm256_and_pd(*a, sk), all);
        };
        let first = foot == feet[0];
        let mut offs = base.map(|b| b + foot * 3);
        let c = T::load4(ptr, &offs, masked);
        let (mut a0, mut b0, h0) = (c[A], c[B], c[H]);
        chk = _mm256_add_pd(chk, h0);
        let mut low0 = _mm256_cmp_pd::<_CMP_LT_OQ>(h0, hthr);
        for f in 0..m {
            offs = offs.map(|o| o + fs);
            if first {
                // run ahead through the four samples (past a sample's end
                // into the next one, which follows it in memory)
                for &o in &offs {
                    let q = ptr.wrapping_add(o + PREFETCH_FRAMES * fs);
                    prefetch(q);
                    prefetch(q.wrapping_add(span));
                }
            }
            let c = T::load4(ptr, &offs, masked);
            let (a1, b1, h1) = (c[A], c[B], c[H]);
            // v = sqrt(dx * dx + dz * dz) * fps, as skate_sample
            let dx = _mm256_sub_pd(a1, a0);
            let dz = _mm256_sub_pd(b1, b0);
            let q = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dz, dz));
            let fast = if window {
                let v = _mm256_mul_pd(_mm256_sqrt_pd(q), fps);
                *vline.add(left + f) = v;
                chk = _mm256_add_pd(chk, v);
                _mm256_cmp_pd::<_CMP_GT_OQ>(v, vthr)
            } else {
                chk = _mm256_add_pd(chk, q);
                _mm256_cmp_pd::<_CMP_GE_OQ>(q, q_fast)
            };
            chk = _mm256_add_pd(chk, h1);
            let low1 = _mm256_cmp_pd::<_CMP_LT_OQ>(h1, hthr);
            *flags.add(f) = _mm256_and_pd(_mm256_and_pd(low0, low1), fast);
            if f >= lag {
                emit(f - lag);
            }
            (a0, b0, low0) = (a1, b1, low1);
        }
        for g in m.saturating_sub(lag)..m {
            emit(g);
        }
    }
    // count: an all-ones lane is the integer -1
    let mut cnt = _mm256_setzero_si256();
    for g in 0..m {
        cnt = _mm256_sub_epi64(cnt, _mm256_castpd_si256(*acc.add(g)));
    }
    let mut c = [0i64; 4];
    _mm256_storeu_si256(c.as_mut_ptr() as *mut __m256i, cnt);
    let mut cs = [0.0f64; 4];
    _mm256_storeu_pd(cs.as_mut_ptr(), chk);
    (c.map(|x| x as f64 / m as f64), cs.iter().all(|x| x.is_finite()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // the kernel's own comparisons, negated
    fn thresholds_are_exact() {
        // the smallest value that passes, and its predecessor that does not
        for &(fps, v, w) in &[(20.0, 0.5, 5usize), (30.0, 0.2, 1), (20.0, 0.1234567, 3), (1.0, 0.0, 2), (20.0, -1.0, 4)] {
            let p = SkateParams { fps, height_threshold: 0.05, velocity_threshold: v, all_feet: false, avg_window: Some(w), up_axis: 1 };
            let th = Thresholds::new(&p);
            let wf = w as f64;
            let below = |x: f64| unkey(key(x) - 1);
            assert!(th.s_fast / wf > v && !(below(th.s_fast) / wf > v), "s: fps={fps} v={v} w={w}");
            assert!(th.q_fast.sqrt() * fps > v, "q: fps={fps} v={v}");
            assert!(!(below(th.q_fast).sqrt() * fps > v) || th.q_fast == f64::NEG_INFINITY);
        }
        for g in [0.0, 1e-300, 0.3, 1.0, 1e300, f64::INFINITY, f64::NAN] {
            assert_eq!(threshold_near(|x| x >= 0.25, g), 0.25);
        }
        assert!(threshold(|_| false).is_nan());
        assert_eq!(threshold(|_| true), f64::NEG_INFINITY);
        for x in [-1e300, -1.0, -0.0, 0.0, 5e-324, 1.0, 7.5, 1e300] {
            assert_eq!(unkey(key(x)).to_bits(), f64::to_bits(x));
        }
    }
}
