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

/// Feet of one pass over the frames (more feet take several passes, whose
/// flags are combined in the scratch accumulator).
const PASS_FEET: usize = 4;

/// Per-worker scratch, one f64x4 (four samples) per frame: the padded speed
/// line and flags of each foot of a pass, and the all/any accumulator of
/// the passes.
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
        Scratch4 { v: vec![z; PASS_FEET * (m + w - 1)], flags: vec![z; PASS_FEET * m], acc: vec![z; m] }
    }

    /// Runs `f` with this thread's scratch for `t` frames and window `w`
    /// (kept between calls: a task is ~5 us, and a call of B=256 has 32
    /// tasks that would each allocate and zero ~37 KB).
    pub(crate) fn with<R>(t: usize, w: usize, f: impl FnOnce(&mut Scratch4) -> R) -> R {
        thread_local! {
            static KEPT: std::cell::RefCell<Option<Scratch4>> = const { std::cell::RefCell::new(None) };
        }
        KEPT.with(|k| {
            let mut k = k.borrow_mut();
            let m = t - 1;
            let fits = k.as_ref().is_some_and(|s| s.v.len() == PASS_FEET * (m + w - 1) && s.acc.len() == m);
            if !fits {
                *k = Some(Scratch4::new(t, w));
            }
            f(k.as_mut().expect("just set"))
        })
    }
}

/// The values of one call that every pass needs.
struct Ctx {
    base: [usize; 4],
    m: usize,
    fs: usize,
    w: usize,
    left: usize,
    lag: usize,
    /// All-ones lanes: "all feet" (and), else zeros: "any foot" (or).
    all: __m256d,
    hthr: __m256d,
    vthr: __m256d,
    fps: __m256d,
    q_fast: __m256d,
    s_fast: __m256d,
    /// Prefetch reach past the first foot's value (to the last foot's).
    span: usize,
    masked: bool,
}

/// Skating ratios of the four samples whose first values are at `base`
/// (offsets into `pos`; `A, B, H` the two horizontal axes and the up axis,
/// `WINDOW` = `p.avg_window.is_some()`); returns the ratios and "the foot values were
/// finite" (when false the caller redoes these samples one at a time: the
/// check is a sum, which finite f64 input can also overflow).
///
/// One pass over the frames per [`PASS_FEET`] feet (so a foot's row is
/// loaded while the other feet's are in L1): speed, contact and flags of
/// frame `f` for each foot, and the window sums / all-any of frame
/// `f - lag` (the window ends `lag = w - 1 - w / 2` frames after its
/// centre), then the last `lag` frames against the zero padding.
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
    assert_eq!(WINDOW, p.avg_window.is_some());
    let w = p.avg_window.unwrap_or(1);
    let left = if WINDOW { w / 2 } else { 0 };
    assert!(!feet.is_empty() && base.iter().all(|&b| b + t * fs <= pos.len()) && feet.iter().all(|&f| f * 3 + 3 <= fs));
    assert!(sc.v.len() == PASS_FEET * (m + w - 1) && sc.flags.len() == PASS_FEET * m && sc.acc.len() == m && A < 3 && B < 3 && H < 3);
    let lo = feet.iter().copied().min().unwrap_or(0);
    let hi = feet.iter().copied().max().unwrap_or(0);
    let cx = Ctx {
        base,
        m,
        fs,
        w,
        left,
        lag: w - 1 - left,
        all: _mm256_castsi256_pd(_mm256_set1_epi64x(if p.all_feet { -1 } else { 0 })),
        hthr: _mm256_set1_pd(p.height_threshold),
        vthr: _mm256_set1_pd(p.velocity_threshold),
        fps: _mm256_set1_pd(p.fps),
        q_fast: _mm256_set1_pd(th.q_fast),
        s_fast: _mm256_set1_pd(th.s_fast),
        span: (hi - lo) * 3 + 2,
        // 4-wide row loads read one value past the joint: mask only when that
        // could pass the end of `pos` (the last rows of the array)
        masked: base.iter().max().copied().unwrap_or(0) + (t - 1) * fs + hi * 3 + 4 > pos.len(),
    };
    let ptr = pos.as_ptr();
    let single = feet.len() <= PASS_FEET;
    let mut cnt = _mm256_setzero_si256();
    let mut chk = _mm256_setzero_pd();
    for (k, chunk) in feet.chunks(PASS_FEET).enumerate() {
        let mode = if single { Mode::Count } else if k == 0 { Mode::Store } else { Mode::Merge };
        let (c, h) = match chunk.len() {
            1 => pass::<T, A, B, H, WINDOW, 1>(ptr, &cx, chunk, lo, mode, sc),
            2 => pass::<T, A, B, H, WINDOW, 2>(ptr, &cx, chunk, lo, mode, sc),
            3 => pass::<T, A, B, H, WINDOW, 3>(ptr, &cx, chunk, lo, mode, sc),
            _ => pass::<T, A, B, H, WINDOW, 4>(ptr, &cx, chunk, lo, mode, sc),
        };
        cnt = _mm256_add_epi64(cnt, c);
        chk = _mm256_add_pd(chk, h);
    }
    if !single {
        // count: an all-ones lane is the integer -1
        for g in 0..m {
            cnt = _mm256_sub_epi64(cnt, _mm256_castpd_si256(sc.acc[g]));
        }
    }
    let mut c = [0i64; 4];
    _mm256_storeu_si256(c.as_mut_ptr() as *mut __m256i, cnt);
    let mut cs = [0.0f64; 4];
    _mm256_storeu_pd(cs.as_mut_ptr(), chk);
    (c.map(|x| x as f64 / m as f64), cs.iter().all(|x| x.is_finite()))
}

/// What a pass does with its frames' all/any flags: count them (the only
/// pass), store them in the accumulator (the first of several) or combine
/// them with it.
#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Count,
    Store,
    Merge,
}

/// One pass over the frames for the `F` feet of `feet`; returns the count
/// (negated, per lane; zero unless `Mode::Count`) and the finiteness sum.
/// `lo` is the lowest foot of the call (the prefetch start).
///
/// # Safety
/// As [`skate4`] after its checks; `feet.len() == F <= PASS_FEET`; the
/// CPU must support AVX2 (enabled here too: the `emit` closure only gets
/// the features of the function it is written in).
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn pass<T: Rows4, const A: usize, const B: usize, const H: usize, const WINDOW: bool, const F: usize>(
    ptr: *const T,
    cx: &Ctx,
    feet: &[usize],
    lo: usize,
    mode: Mode,
    sc: &mut Scratch4,
) -> (__m256i, __m256d) {
    let (m, fs, w, left, lag) = (cx.m, cx.fs, cx.w, cx.left, cx.lag);
    assert!(feet.len() == F && F <= PASS_FEET && sc.acc.len() == m);
    let vl = m + w - 1;
    let (vline, flags, acc) = (sc.v.as_mut_ptr(), sc.flags.as_mut_ptr(), sc.acc.as_mut_ptr());
    let zero = _mm256_setzero_pd();
    let mut chk = zero;
    let mut cnt = _mm256_setzero_si256();
    // zero padding of each foot's speed line (the middle is written below)
    for k in 0..F {
        for q in (0..left).chain(left + m..vl) {
            *vline.add(k * vl + q) = zero;
        }
    }
    // window sums s of frame g (scipy's running sum, as window_sums, in
    // every lane), the feet's flags, their all/any, then count / store / merge
    let mut s = [zero; F];
    let mut emit = |g: usize| {
        let mut fl = cx.all;
        for k in 0..F {
            let v = vline.add(k * vl);
            let mut sk = *flags.add(k * m + g);
            if WINDOW {
                if g == 0 {
                    for q in 0..w {
                        s[k] = _mm256_add_pd(s[k], *v.add(q));
                    }
                } else {
                    s[k] = _mm256_add_pd(s[k], _mm256_sub_pd(*v.add(g + w - 1), *v.add(g - 1)));
                }
                sk = _mm256_and_pd(sk, _mm256_cmp_pd::<_CMP_GE_OQ>(s[k], cx.s_fast));
            }
            fl = _mm256_blendv_pd(_mm256_or_pd(fl, sk), _mm256_and_pd(fl, sk), cx.all);
        }
        match mode {
            Mode::Count => cnt = _mm256_sub_epi64(cnt, _mm256_castpd_si256(fl)),
            Mode::Store => *acc.add(g) = fl,
            Mode::Merge => {
                let a = acc.add(g);
                *a = _mm256_blendv_pd(_mm256_or_pd(*a, fl), _mm256_and_pd(*a, fl), cx.all);
            }
        }
    };
    let mut offs = [[0usize; 4]; F];
    let mut a0 = [zero; F];
    let mut b0 = [zero; F];
    let mut low0 = [zero; F];
    for k in 0..F {
        offs[k] = cx.base.map(|b| b + feet[k] * 3);
        let c = T::load4(ptr, &offs[k], cx.masked);
        (a0[k], b0[k]) = (c[A], c[B]);
        chk = _mm256_add_pd(chk, c[H]);
        low0[k] = _mm256_cmp_pd::<_CMP_LT_OQ>(c[H], cx.hthr);
    }
    let mut pre = cx.base.map(|b| b + lo * 3 + PREFETCH_FRAMES * fs);
    for f in 0..m {
        // run ahead through the four samples (past a sample's end into the
        // next one, which follows it in memory)
        for o in pre.iter_mut() {
            *o += fs;
            let q = ptr.wrapping_add(*o);
            prefetch(q);
            prefetch(q.wrapping_add(cx.span));
        }
        for k in 0..F {
            offs[k] = offs[k].map(|o| o + fs);
            let c = T::load4(ptr, &offs[k], cx.masked);
            let (a1, b1, h1) = (c[A], c[B], c[H]);
            // v = sqrt(dx * dx + dz * dz) * fps, as skate_sample
            let dx = _mm256_sub_pd(a1, a0[k]);
            let dz = _mm256_sub_pd(b1, b0[k]);
            let q = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dz, dz));
            let fast = if WINDOW {
                let v = _mm256_mul_pd(_mm256_sqrt_pd(q), cx.fps);
                *vline.add(k * vl + left + f) = v;
                chk = _mm256_add_pd(chk, v);
                _mm256_cmp_pd::<_CMP_GT_OQ>(v, cx.vthr)
            } else {
                chk = _mm256_add_pd(chk, q);
                _mm256_cmp_pd::<_CMP_GE_OQ>(q, cx.q_fast)
            };
            chk = _mm256_add_pd(chk, h1);
            let low1 = _mm256_cmp_pd::<_CMP_LT_OQ>(h1, cx.hthr);
            *flags.add(k * m + f) = _mm256_and_pd(_mm256_and_pd(low0[k], low1), fast);
            (a0[k], b0[k], low0[k]) = (a1, b1, low1);
        }
        if f >= lag {
            emit(f - lag);
        }
    }
    for g in m.saturating_sub(lag)..m {
        emit(g);
    }
    (cnt, chk)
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
