//! Motion-quality metric kernels over global joint positions.
//!
//! Positions are flat `n * T * J * 3` (metres). Definitions follow the
//! reference code cited in `research-anchors.md` §2:
//! - jerk (FlowMDM `calculate_jerk`): third forward difference per frame,
//!   no division by dt, L1 over xyz, max over joints -> `n * (T-3)`;
//! - foot skating (CondMDI `calculate_skating_ratio`, parameterised);
//! - keyframe error (CondMDI `compute_kps_error_arbitrary`): mean over
//!   joints of the L2 error, mean over the sample's keyframes;
//! - MPJPE: mean over frames and joints of the L2 error.
//!
//! Every kernel also reports NaN/inf in the data it reads, as
//! `CoreError::Value(arg, "contains NaN or infinite values")`, without a
//! separate scan: the pass carries a cheap "poison" accumulator (`x * 0` is 0
//! for finite `x` and NaN otherwise; the AVX2 jerk sums its non-negative
//! joint sums instead, and the L2 sums are NaN/inf themselves). Only when that
//! flags something is the read data scanned, to name the argument (or, when
//! the inputs are finite and only the fast arithmetic overflowed, the pass is
//! redone in `f64`).
//!
//! Arithmetic: float32 input is computed in f32 (per-element work, so it
//! vectorises twice as wide), with per-sample sums accumulated in f64;
//! float64 input in f64. The generic inner loops run over fixed-size chunks
//! of whole joints (8 / 4 xyz triples of one frame, contiguous) so that LLVM
//! turns them into SIMD; an AVX2 build of each per-sample body is picked at
//! run time when the CPU has it, and float32 input has hand-written AVX2
//! bodies (module `avx2`: jerk, L2 sums; foot skating for both dtypes in
//! `skate4`). No FMA anywhere. The AVX2 L2 sums add in another order (and
//! sum up to 4 groups of 8 joints in f32 before the f64 accumulators), the
//! AVX2 jerk takes the third difference as differences of differences, so
//! both differ from the generic code in the last bits (tested against f64:
//! within 1e-6 / 2e-6 relative); the foot-skating ratios are the same
//! bits.
//!
//! Threads: calls of at least [`PAR_MIN_VALUES`] (weighted) values, and
//! smaller ones while the helper threads are awake, split the samples into
//! tasks of about [`TASK_MIN_VALUES`] values (at least ~8 tasks) that the
//! calling thread starts on at once and the helper threads share when they
//! get to run (`par`: the caller never blocks on a sleeping pool).

// Index loops mirror the math (frames, windows) more clearly than iterators.
#![allow(clippy::needless_range_loop)]

use std::ops::{Add, Mul, Sub};

use crate::error::{CoreError, Result};
use crate::rotation::Real;

mod par;
pub use par::{team_stats, DEFAULT_SPINCOUNT};
#[cfg(target_arch = "x86_64")]
mod skate4;

/// Below this many values read (times the kernel's cost weight), a call runs
/// on the calling thread only unless the helpers are awake: waking a
/// sleeping helper costs the caller up to ~30 us and the helper starts
/// 40-100 us later on the 2-core VM, so it pays only for calls of ~0.1 ms
/// or more.
pub const PAR_MIN_VALUES: usize = 1 << 19;
/// Smallest parallel task (values read times the cost weight), ~20-40 us of
/// work: also the most a caller waits for a helper's last chunk. Smaller
/// tasks lost more to the shared task counter's cache line going back and
/// forth between the cores than they gained in balance (MPJPE at B=256:
/// 0.3-0.38 ms with 2^15-2^16, 0.23-0.34 ms with 2^17).
pub const TASK_MIN_VALUES: usize = 1 << 17;

/// The float types of the kernels (f32, f64): arithmetic + exact casts.
pub trait Flt: Real + PartialOrd + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> {
    const ZERO: Self;
    const THREE: Self;
    const NEG_INF: Self;
    fn from_f32(v: f32) -> Self;
    /// Exact conversion between the two float types (widening or rounding).
    fn cast<U: Flt>(self) -> U;
    fn abs(self) -> Self;
    fn sqrt(self) -> Self;
    fn is_finite(self) -> bool;
    /// `true` for f32 (arithmetic that may overflow where f64 would not).
    const NARROW: bool;
}

impl Flt for f32 {
    const ZERO: Self = 0.0;
    const THREE: Self = 3.0;
    const NEG_INF: Self = f32::NEG_INFINITY;
    const NARROW: bool = true;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v
    }
    #[inline(always)]
    fn cast<U: Flt>(self) -> U {
        U::from_f32(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

impl Flt for f64 {
    const ZERO: Self = 0.0;
    const THREE: Self = 3.0;
    const NEG_INF: Self = f64::NEG_INFINITY;
    const NARROW: bool = false;
    #[inline(always)]
    fn from_f32(v: f32) -> Self {
        v as f64
    }
    #[inline(always)]
    fn cast<U: Flt>(self) -> U {
        U::from_f64(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

fn check_len(arg: &str, got: usize, want: usize, what: &str) -> Result<()> {
    if got != want {
        return Err(CoreError::Shape(arg.into(), format!("expected {want} values ({what}), got {got}")));
    }
    Ok(())
}

fn nonfinite(arg: &str) -> CoreError {
    CoreError::Value(arg.into(), "contains NaN or infinite values".into())
}

fn all_finite<T: Flt>(d: &[T]) -> bool {
    let tasks = d.len().div_ceil(TASK_MIN_VALUES);
    par::run_chunks(tasks, par::use_team(d.len(), PAR_MIN_VALUES), |i| {
        d[i * TASK_MIN_VALUES..((i + 1) * TASK_MIN_VALUES).min(d.len())].iter().all(|v| v.is_finite())
    })
}

/// Runs `task(lo, hi)` over sample ranges covering `0..n`: one range on
/// this thread for small calls, else tasks of about [`TASK_MIN_VALUES`]
/// (weighted) values shared with helper threads (see [`par`]). `cost` is
/// the kernel's weight per value read (1 for streaming kernels). Returns
/// whether every task returned true.
fn par_samples<G>(n: usize, values_per_sample: usize, cost: usize, task: G) -> bool
where
    G: Fn(usize, usize) -> bool + Sync,
{
    par_samples_sized(n, values_per_sample, cost, TASK_MIN_VALUES, task)
}

/// [`par_samples`] with tasks of about `task_values` (weighted) values.
fn par_samples_sized<G>(n: usize, values_per_sample: usize, cost: usize, task_values: usize, task: G) -> bool
where
    G: Fn(usize, usize) -> bool + Sync,
{
    let per = values_per_sample.max(1).saturating_mul(cost.max(1));
    let parallel = par::use_team(n.saturating_mul(per), PAR_MIN_VALUES);
    if !parallel || n < 2 {
        return task(0, n);
    }
    // small calls (awake helpers) still get ~8 tasks, for balance
    let total = n.saturating_mul(per);
    let task_values = task_values.min((total / 8).max(par::AWAKE_MIN_VALUES / 4));
    let per_task = (task_values / per).max(1);
    par::run_chunks(n.div_ceil(per_task), parallel, |i| task(i * per_task, ((i + 1) * per_task).min(n)))
}

/// A raw output pointer shared by tasks that write disjoint ranges.
struct OutPtr<T>(*mut T);
// SAFETY: only used to hand disjoint sub-slices of one `&mut [T]` to tasks.
unsafe impl<T: Send> Send for OutPtr<T> {}
unsafe impl<T: Send> Sync for OutPtr<T> {}
impl<T> OutPtr<T> {
    /// # Safety
    /// `lo..lo + len` must be in bounds and not handed to any other task.
    #[inline(always)]
    unsafe fn slice<'a>(&self, lo: usize, len: usize) -> &'a mut [T] {
        std::slice::from_raw_parts_mut(self.0.add(lo), len)
    }
}

/// Runs `f(range_start, samples, out_chunk) -> finite` over sample ranges
/// (see [`par_samples`]); `out` holds `chunk` outputs per sample. Returns
/// whether every sample was finite.
fn for_sample_ranges<T: Send, F>(out: &mut [T], chunk: usize, values_per_sample: usize, cost: usize, f: F) -> bool
where
    F: Fn(usize, usize, &mut [T]) -> bool + Sync,
{
    if chunk == 0 {
        return true;
    }
    let n = out.len() / chunk;
    let ptr = OutPtr(out.as_mut_ptr());
    par_samples(n, values_per_sample, cost, |lo, hi| {
        // SAFETY: the ranges of par_samples are disjoint and within 0..n
        let o = unsafe { ptr.slice(lo * chunk, (hi - lo) * chunk) };
        f(lo, hi, o)
    })
}

/// Runs `f(sample, out_chunk) -> finite` over the samples (serially for small
/// calls), returns whether every sample was finite.
fn for_samples<T: Send, F>(out: &mut [T], chunk: usize, values_per_sample: usize, f: F) -> bool
where
    F: Fn(usize, &mut [T]) -> bool + Sync,
{
    for_sample_ranges(out, chunk, values_per_sample, 1, |lo, _, o| {
        o.chunks_mut(chunk).enumerate().fold(true, |ok, (k, oc)| f(lo + k, oc) & ok)
    })
}

/// Picks the AVX2 build of a per-sample body when the CPU has AVX2.
macro_rules! dispatch {
    ($body:ident, $avx:ident, <$($g:ident),*>, ($($a:ident: $t:ty),*) -> $r:ty) => {{
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $avx<$($g: Flt),*>($($a: $t),*) -> $r {
            $body::<$($g),*>($($a),*)
        }
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                (|$($a: $t),*| unsafe { $avx::<$($g),*>($($a),*) }) as fn($($t),*) -> $r
            } else {
                $body::<$($g),*> as fn($($t),*) -> $r
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            $body::<$($g),*> as fn($($t),*) -> $r
        }
    }};
}


// ---------------------------------------------------------------- AVX2 f32

/// Hand-written AVX2 bodies for float32 input (the hot path): an xyz
/// triple per joint does not map onto SIMD lanes by itself, and LLVM turns
/// the per-joint sums into scalar shuffles; here 8 joints (24 floats, 3
/// registers) are de-interleaved with 6 blends + 2 permutes (the joints end
/// up in a fixed lane order, which neither a sum over joints nor a max over
/// one frame's joints depends on).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    #[inline(always)]
    unsafe fn hmax(v: __m256) -> f32 {
        let m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
        let m = _mm_max_ss(m, _mm_shuffle_ps::<1>(m, m));
        _mm_cvtss_f32(m)
    }

    #[inline(always)]
    unsafe fn hsum_pd(v: __m256d) -> f64 {
        let s = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd::<1>(v));
        _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)))
    }

    /// Frames per block of the jerk kernel (the block's rows and per-frame
    /// maxima stay in L1 while its column groups go over it).
    pub const JERK_BLOCK: usize = 32;

    /// Running differences of one column group (8 joints, 3 vectors) down
    /// the frames: the first and second differences at the last row read.
    #[derive(Clone, Copy)]
    pub struct Col {
        u: [__m256; 3],
        w: [__m256; 3],
    }

    impl Col {
        /// # Safety
        /// The CPU must support AVX (AVX2 callers).
        #[inline(always)]
        pub unsafe fn zero() -> Col {
            let z = _mm256_setzero_ps();
            Col { u: [z; 3], w: [z; 3] }
        }
    }

    /// Jerk of one sample (`j >= 8` joints, `t = out.len() + 3` frames);
    /// `cols` is scratch for `j.div_ceil(8)` column groups, `m` for
    /// [`JERK_BLOCK`] per-frame maxima. Returns "all finite".
    ///
    /// A frame's joints are split into column groups of 8 joints (24
    /// floats; the last one ends at the row's end and overlaps the one
    /// before when `j % 8 != 0`: harmless for a max). Each group goes down
    /// the frames keeping its first difference `u` and second difference `w`
    /// in registers, so a frame costs two loads per vector (this row and the
    /// last): `u' = x - x_prev`, `w' = u' - u`, `d3 = w' - w` (the third difference,
    /// `x[f] - 3x[f-1] + 3x[f-2] - x[f-3]`, as differences of differences:
    /// not the generic code's bits, and closer to exact, since the
    /// differences of nearby positions round less than `3 * x`). The
    /// group's `|dx| + |dy| + |dz|` go into the frame's running max over
    /// the groups.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn jerk_sample(p: &[f32], j: usize, out: &mut [f32], cols: &mut [Col], m: &mut [__m256]) -> bool {
        let fs = j * 3;
        let nfr = out.len();
        let t = nfr + 3;
        let ng = j.div_ceil(8);
        assert!(j >= 8 && p.len() >= t * fs && cols.len() >= ng && m.len() >= JERK_BLOCK);
        let sign = _mm256_set1_ps(-0.0);
        let base = p.as_ptr();
        let col_off = |gi: usize| if gi + 1 == ng { fs - 24 } else { gi * 24 };
        let ld = |f: usize, c: usize, r: usize| _mm256_loadu_ps(base.add(f * fs + c + r * 8));
        // frames 0..3 start the differences
        for (gi, st) in cols[..ng].iter_mut().enumerate() {
            let c = col_off(gi);
            for r in 0..3 {
                let (x0, x1, x2) = (ld(0, c, r), ld(1, c, r), ld(2, c, r));
                let u1 = _mm256_sub_ps(x1, x0);
                let u2 = _mm256_sub_ps(x2, x1);
                st.u[r] = u2;
                st.w[r] = _mm256_sub_ps(u2, u1);
            }
        }
        // sum of all joint sums: NaN/inf when any input is (every value enters
        // some frame's difference), or when the f32 arithmetic overflowed
        let mut chk = _mm256_setzero_ps();
        let mp = m.as_mut_ptr();
        let mut o0 = 0;
        while o0 < nfr {
            let nb = JERK_BLOCK.min(nfr - o0);
            for (gi, st) in cols[..ng].iter_mut().enumerate() {
                let c = col_off(gi);
                let mut s = *st;
                // one frame of the group: its joint sums, the state moved on
                let step = |s: &mut Col, f: usize| -> __m256 {
                    let mut a = [_mm256_setzero_ps(); 3];
                    for r in 0..3 {
                        // the previous row is reloaded (an L1 hit) rather than
                        // kept: 6 state registers per group, not 9 (AVX2 has 16)
                        let u = _mm256_sub_ps(ld(f, c, r), ld(f - 1, c, r));
                        let w = _mm256_sub_ps(u, s.u[r]);
                        a[r] = _mm256_andnot_ps(sign, _mm256_sub_ps(w, s.w[r]));
                        s.u[r] = u;
                        s.w[r] = w;
                    }
                    sum3_unordered(a[0], a[1], a[2])
                };
                if gi == 0 {
                    for k in 0..nb {
                        let v = step(&mut s, o0 + k + 3);
                        chk = _mm256_add_ps(chk, v);
                        *mp.add(k) = v;
                    }
                } else {
                    for k in 0..nb {
                        let v = step(&mut s, o0 + k + 3);
                        chk = _mm256_add_ps(chk, v);
                        *mp.add(k) = _mm256_max_ps(*mp.add(k), v);
                    }
                }
                *st = s;
            }
            for k in 0..nb {
                *out.get_unchecked_mut(o0 + k) = hmax(*mp.add(k));
            }
            o0 += nb;
        }
        let mut cs = [0.0f32; 8];
        _mm256_storeu_ps(cs.as_mut_ptr(), chk);
        cs.iter().fold(0.0f32, |s, &x| s + x).is_finite()
    }

    /// `e[0..24]` = xyz of 8 joints in `a, b, c`; returns `(x + y) + z` per
    /// joint in the lane order [`UNORDERED`] (for sums over joints, where
    /// the order does not matter): the x blend is left in place and y, z
    /// (which the blends leave rotated by one and two lanes against x) are
    /// rotated back: 2 permutes, where joint order would take 3.
    #[inline(always)]
    unsafe fn sum3_unordered(a: __m256, b: __m256, c: __m256) -> __m256 {
        let x = _mm256_blend_ps::<0x24>(_mm256_blend_ps::<0x92>(a, b), c);
        let y = _mm256_blend_ps::<0x49>(_mm256_blend_ps::<0x24>(a, b), c);
        let z = _mm256_blend_ps::<0x92>(_mm256_blend_ps::<0x49>(a, b), c);
        let y = _mm256_permutevar8x32_ps(y, _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 0));
        let z = _mm256_permutevar8x32_ps(z, _mm256_setr_epi32(2, 3, 4, 5, 6, 7, 0, 1));
        _mm256_add_ps(_mm256_add_ps(x, y), z)
    }

    /// Joint (0..8) of each lane of [`sum3_unordered`].
    const UNORDERED: [i32; 8] = [0, 3, 6, 1, 4, 7, 2, 5];

    /// Layout of the rows of one L2-sum call: `len` floats (whole joints),
    /// `groups` full groups of 8 joints, and when `len` is not a multiple of
    /// 24 a last group at `len - 24` (overlapping) whose lanes of joints
    /// already summed are masked off.
    #[derive(Clone, Copy)]
    pub struct Rows {
        len: usize,
        groups: usize,
        tail: Option<__m256>,
    }

    impl Rows {
        /// `None` for rows shorter than one group (8 joints).
        #[inline(always)]
        pub unsafe fn new(len: usize) -> Option<Rows> {
            if len < 24 {
                return None;
            }
            let rem = (len % 24) / 3;
            let tail = (rem > 0).then(|| {
                // keep the lanes of the group's last `rem` joints
                let order = _mm256_loadu_si256(UNORDERED.as_ptr() as *const __m256i);
                _mm256_castsi256_ps(_mm256_cmpgt_epi32(order, _mm256_set1_epi32(7 - rem as i32)))
            });
            Some(Rows { len, groups: len / 24, tail })
        }
    }

    /// Per-joint `|p - g|_2` of the 8 joints at `p`, `g` (lane order [`UNORDERED`]).
    #[inline(always)]
    unsafe fn l2_group(pp: *const f32, gp: *const f32) -> __m256 {
        let mut q = [_mm256_setzero_ps(); 3];
        for (r, qr) in q.iter_mut().enumerate() {
            let d = _mm256_sub_ps(_mm256_loadu_ps(pp.add(r * 8)), _mm256_loadu_ps(gp.add(r * 8)));
            *qr = _mm256_mul_ps(d, d);
        }
        _mm256_sqrt_ps(sum3_unordered(q[0], q[1], q[2]))
    }

    /// f64 accumulators (lanes 0-3, 4-7) of per-joint L2 errors.
    #[derive(Clone, Copy)]
    pub struct Acc(__m256d, __m256d);

    impl Acc {
        #[inline(always)]
        pub unsafe fn zero() -> Acc {
            Acc(_mm256_setzero_pd(), _mm256_setzero_pd())
        }

        #[inline(always)]
        unsafe fn add(&mut self, s: __m256) {
            self.0 = _mm256_add_pd(self.0, _mm256_cvtps_pd(_mm256_castps256_ps128(s)));
            self.1 = _mm256_add_pd(self.1, _mm256_cvtps_pd(_mm256_extractf128_ps::<1>(s)));
        }

        #[inline(always)]
        pub unsafe fn sum(self) -> f64 {
            hsum_pd(_mm256_add_pd(self.0, self.1))
        }
    }

    /// Groups summed in f32 before they go into the f64 accumulators (a
    /// partial sum of <= 4 non-negative values: relative error <= 2e-7).
    const F32_RUN: usize = 4;

    /// Adds the per-joint `|p - g|_2` of one row (`r.len` floats at `p`,
    /// `g`) to `acc`.
    ///
    /// # Safety
    /// `p`, `g` must hold `r.len` floats; the CPU must support AVX2.
    #[inline(always)]
    pub unsafe fn l2_row(p: *const f32, g: *const f32, r: &Rows, acc: &mut Acc) {
        let mut k = 0;
        while k < r.groups {
            let end = (k + F32_RUN).min(r.groups);
            let mut s = l2_group(p.add(k * 24), g.add(k * 24));
            for q in k + 1..end {
                s = _mm256_add_ps(s, l2_group(p.add(q * 24), g.add(q * 24)));
            }
            if end == r.groups {
                if let Some(keep) = r.tail {
                    let o = r.len - 24;
                    s = _mm256_add_ps(s, _mm256_and_ps(l2_group(p.add(o), g.add(o)), keep));
                }
            }
            acc.add(s);
            k = end;
        }
    }

    /// Sum over the xyz triples of `|p - g|_2` (f32 math, f64 sums).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn l2_sum(p: &[f32], g: &[f32]) -> f64 {
        let len = p.len().min(g.len());
        match Rows::new(len) {
            Some(r) => {
                let mut acc = Acc::zero();
                l2_row(p.as_ptr(), g.as_ptr(), &r, &mut acc);
                acc.sum()
            }
            None => super::l2_sum::<f32, f32>(&p[..len], &g[..len]),
        }
    }

    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn mpjpe_sample(p: &[f32], g: &[f32], o: &mut [f32]) -> bool {
        let s = l2_sum(p, g);
        o[0] = (s / (p.len() / 3) as f64) as f32;
        s.is_finite()
    }

    /// [`super::kpe_range`] with the AVX2 row sums (one set of vector
    /// accumulators per sample, reduced once). Rows of 8..=39 joints run
    /// through a build with the group count fixed at compile time
    /// ([`Fixed`]: no group loop per key).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn kpe_range(p: &[f32], g: &[f32], ks: &super::KeySet<'_>, lo: usize, hi: usize, ss: usize, fs: usize, o: &mut [f32]) -> bool {
        let Some(rows) = Rows::new(fs) else {
            return super::kpe_range::<f32, f32>(p, g, ks, lo, hi, ss, fs, o);
        };
        assert!(hi - lo <= o.len() && hi <= ks.samples() && p.len() >= ks.samples() * ss && g.len() == p.len());
        assert!(ks.max_key() * fs + fs <= ss);
        match (rows.groups, rows.tail) {
            (1, None) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<1, false>(rows)),
            (1, Some(_)) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<1, true>(rows)),
            (2, None) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<2, false>(rows)),
            (2, Some(_)) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<2, true>(rows)),
            (3, None) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<3, false>(rows)),
            (3, Some(_)) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<3, true>(rows)),
            (4, None) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<4, false>(rows)),
            (4, Some(_)) => kpe_loop(p, g, ks, lo, hi, ss, fs, o, Fixed::<4, true>(rows)),
            _ => kpe_loop(p, g, ks, lo, hi, ss, fs, o, rows),
        }
    }

    /// Adds the per-joint `|p - g|_2` of one keyframe row to the accumulators.
    trait RowSum: Copy {
        /// # Safety
        /// `p`, `g` must hold one row; the CPU must support AVX2.
        unsafe fn add(self, p: *const f32, g: *const f32, acc: &mut Acc);
    }

    /// Any row layout: the group loop of [`l2_row`].
    impl RowSum for Rows {
        #[inline(always)]
        unsafe fn add(self, p: *const f32, g: *const f32, acc: &mut Acc) {
            l2_row(p, g, &self, acc);
        }
    }

    /// Rows of `G <= 4` full groups (and a masked tail group when `TAIL`),
    /// unrolled at compile time; the same sums as [`l2_row`] for these rows.
    #[derive(Clone, Copy)]
    struct Fixed<const G: usize, const TAIL: bool>(Rows);

    impl<const G: usize, const TAIL: bool> RowSum for Fixed<G, TAIL> {
        #[inline(always)]
        unsafe fn add(self, p: *const f32, g: *const f32, acc: &mut Acc) {
            let fs = self.0.len;
            // G <= 4 groups: one f32 run (as l2_row with F32_RUN = 4)
            let mut s = l2_group(p, g);
            for q in 1..G {
                s = _mm256_add_ps(s, l2_group(p.add(q * 24), g.add(q * 24)));
            }
            if TAIL {
                let keep = self.0.tail.unwrap_or(_mm256_setzero_ps());
                s = _mm256_add_ps(s, _mm256_and_ps(l2_group(p.add(fs - 24), g.add(fs - 24)), keep));
            }
            acc.add(s);
        }
    }

    /// Keyframe error of samples `lo..hi` (as [`super::kpe_range`]) with the
    /// row sum `row`, rows prefetched [`super::KPE_AHEAD`] keys ahead.
    ///
    /// # Safety
    /// As [`kpe_range`] after its checks; `row` fits rows of `fs` floats.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn kpe_loop<R: RowSum>(p: &[f32], g: &[f32], ks: &super::KeySet<'_>, lo: usize, hi: usize, ss: usize, fs: usize, o: &mut [f32], row: R) -> bool {
        let mut pf = super::KeyPrefetch::new(ks, lo, hi);
        let j = fs / 3;
        let mut ok = true;
        for i in lo..hi {
            let mut acc = Acc::zero();
            let keys = ks.of(i);
            for &k in keys {
                pf.ahead(p, g, ss, fs);
                // in bounds: asserted by the caller (sample i < n, key row inside the sample)
                let off = i * ss + k as usize * fs;
                row.add(p.as_ptr().add(off), g.as_ptr().add(off), &mut acc);
            }
            let sum = acc.sum();
            o[i - lo] = (sum / (keys.len() * j) as f64) as f32;
            ok &= sum.is_finite();
        }
        ok
    }
}

/// `true` when `T` and `A` are both f32 and the CPU has AVX2.
#[inline]
fn use_avx2_f32<T: 'static, A: 'static>() -> bool {
    use std::any::TypeId;
    #[cfg(target_arch = "x86_64")]
    {
        TypeId::of::<T>() == TypeId::of::<f32>()
            && TypeId::of::<A>() == TypeId::of::<f32>()
            && std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `&[T]` as `&[f32]`; only called when `T` is f32 (checked by TypeId).
#[inline]
fn as_f32<T: 'static>(x: &[T]) -> &[f32] {
    assert_eq!(std::any::TypeId::of::<T>(), std::any::TypeId::of::<f32>());
    // SAFETY: T is f32 (asserted), same layout and lifetime.
    unsafe { std::slice::from_raw_parts(x.as_ptr() as *const f32, x.len()) }
}

/// `&[T]` as `&[f64]`; only called when `T` is f64 (checked by TypeId).
#[inline]
fn as_f64<T: 'static>(x: &[T]) -> &[f64] {
    assert_eq!(std::any::TypeId::of::<T>(), std::any::TypeId::of::<f64>());
    // SAFETY: T is f64 (asserted), same layout and lifetime.
    unsafe { std::slice::from_raw_parts(x.as_ptr() as *const f64, x.len()) }
}

#[inline]
fn as_f32_mut<T: 'static>(x: &mut [T]) -> &mut [f32] {
    assert_eq!(std::any::TypeId::of::<T>(), std::any::TypeId::of::<f32>());
    // SAFETY: T is f32 (asserted), same layout; the borrow is unique.
    unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr() as *mut f32, x.len()) }
}

// ---------------------------------------------------------------- jerk

/// `N = 3 * joints` values of four consecutive frames: per joint
/// `sum_xyz |(d - a) + 3 (b - c)|` (as the AVX2 code: same bits); folds the
/// joint maxima into `m` and the poison `s * 0` into `chk`.
#[inline(always)]
fn jerk_chunk<T: Flt, A: Flt, const N: usize>(a: &[T], b: &[T], c: &[T], d: &[T], m: &mut A, chk: &mut A) {
    let (a, b, c, d) = (&a[..N], &b[..N], &c[..N], &d[..N]);
    let mut v = [A::ZERO; N];
    for k in 0..N {
        let x = (d[k].cast::<A>() - a[k].cast::<A>()) + A::THREE * (b[k].cast::<A>() - c[k].cast::<A>());
        v[k] = x.abs();
    }
    let mut mm = *m;
    let mut cc = *chk;
    for q in 0..N / 3 {
        let s = (v[3 * q] + v[3 * q + 1]) + v[3 * q + 2];
        mm = if s > mm { s } else { mm };
        cc = cc + s * A::ZERO;
    }
    *m = mm;
    *chk = cc;
}

/// One sample (`t * j * 3` values) -> `t - 3` jerks; returns "all finite".
#[inline(always)]
fn jerk_sample<T: Flt, A: Flt>(p: &[T], j: usize, out: &mut [T]) -> bool {
    let fs = j * 3;
    let mut chk = A::ZERO;
    for (f, o) in out.iter_mut().enumerate() {
        let a = &p[f * fs..(f + 1) * fs];
        let b = &p[(f + 1) * fs..(f + 2) * fs];
        let c = &p[(f + 2) * fs..(f + 3) * fs];
        let d = &p[(f + 3) * fs..(f + 4) * fs];
        let mut m = if j == 0 { A::ZERO } else { A::NEG_INF };
        jerk_tail::<T, A>(a, b, c, d, &mut m, &mut chk);
        *o = m.cast::<T>();
    }
    chk.is_finite()
}

/// Rows `a..d` (same length, whole joints) of four frames into `m`, `chk`.
#[inline(always)]
fn jerk_tail<T: Flt, A: Flt>(a: &[T], b: &[T], c: &[T], d: &[T], m: &mut A, chk: &mut A) {
    let fs = a.len();
    let mut i = 0;
    while i + 24 <= fs {
        jerk_chunk::<T, A, 24>(&a[i..], &b[i..], &c[i..], &d[i..], m, chk);
        i += 24;
    }
    if i + 12 <= fs {
        jerk_chunk::<T, A, 12>(&a[i..], &b[i..], &c[i..], &d[i..], m, chk);
        i += 12;
    }
    while i + 3 <= fs {
        jerk_chunk::<T, A, 3>(&a[i..], &b[i..], &c[i..], &d[i..], m, chk);
        i += 3;
    }
}

fn jerk_pass<T: Flt, A: Flt>(pos: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> bool {
    let body = dispatch!(jerk_sample, jerk_sample_avx2, <T, A>, (p: &[T], j: usize, o: &mut [T]) -> bool);
    let ss = t * j * 3;
    let _ = n;
    #[cfg(target_arch = "x86_64")]
    if j >= 8 && use_avx2_f32::<T, A>() {
        let pos = as_f32(pos);
        return for_sample_ranges(as_f32_mut(out), t - 3, ss, 1, |lo, _, o| {
            // SAFETY (all avx2:: calls): use_avx2_f32 checked the CPU.
            let mut cols = vec![unsafe { avx2::Col::zero() }; j.div_ceil(8)];
            let mut m = vec![unsafe { std::arch::x86_64::_mm256_setzero_ps() }; avx2::JERK_BLOCK];
            o.chunks_exact_mut(t - 3).enumerate().fold(true, |ok, (k, oc)| {
                let i = lo + k;
                ok & unsafe { avx2::jerk_sample(&pos[i * ss..(i + 1) * ss], j, oc, &mut cols, &mut m) }
            })
        });
    }
    for_samples(out, t - 3, ss, |i, o| body(&pos[i * ss..(i + 1) * ss], j, o))
}

/// Per-frame jerk, `out` is `n * (t - 3)`; needs `t >= 4`. NaN/inf in `pos`
/// is an error.
pub fn jerk<T: Flt>(pos: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    if t < 4 {
        return Err(CoreError::Shape("pos".into(), format!("need T >= 4 frames for jerk, got {t}")));
    }
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n * (t - 3), "(B, T-3)")?;
    if n == 0 {
        return Ok(());
    }
    // every value enters some frame's difference with a weight of +-1 or +-3,
    // so NaN/inf input makes the poison NaN
    if jerk_pass::<T, T>(pos, n, t, j, out) {
        return Ok(());
    }
    if !all_finite(pos) {
        return Err(nonfinite("pos"));
    }
    if T::NARROW {
        jerk_pass::<T, f64>(pos, n, t, j, out); // finite input, f32 overflow: redo in f64
    }
    Ok(())
}

// ---------------------------------------------------------------- L2 error

/// `N = 3 * joints` values: adds each joint's `|p - g|_2` to the lanes of `acc`.
#[inline(always)]
fn l2_chunk<T: Flt, A: Flt, const N: usize>(p: &[T], g: &[T], acc: &mut [f64; 8]) {
    let (p, g) = (&p[..N], &g[..N]);
    let mut q = [A::ZERO; N];
    for k in 0..N {
        let d = p[k].cast::<A>() - g[k].cast::<A>();
        q[k] = d * d;
    }
    for k in 0..N / 3 {
        acc[k] += ((q[3 * k] + q[3 * k + 1]) + q[3 * k + 2]).sqrt().to_f64();
    }
}

/// Sum over the xyz triples of `p`, `g` (same length) of `|p - g|_2`, in f64.
#[inline(always)]
fn l2_sum<T: Flt, A: Flt>(p: &[T], g: &[T]) -> f64 {
    let len = p.len().min(g.len());
    let mut acc = [0.0f64; 8];
    let mut i = 0;
    while i + 24 <= len {
        l2_chunk::<T, A, 24>(&p[i..], &g[i..], &mut acc);
        i += 24;
    }
    if i + 12 <= len {
        l2_chunk::<T, A, 12>(&p[i..], &g[i..], &mut acc);
        i += 12;
    }
    while i + 3 <= len {
        l2_chunk::<T, A, 3>(&p[i..], &g[i..], &mut acc);
        i += 3;
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
}

#[inline(always)]
fn mpjpe_sample<T: Flt, A: Flt>(p: &[T], g: &[T], o: &mut [T]) -> bool {
    let joints = p.len() / 3;
    let s = l2_sum::<T, A>(p, g);
    o[0] = T::from_f64(s / joints as f64);
    s.is_finite()
}

fn mpjpe_pass<T: Flt, A: Flt>(pos: &[T], gt: &[T], ss: usize, out: &mut [T]) -> bool {
    let body = dispatch!(mpjpe_sample, mpjpe_sample_avx2, <T, A>, (p: &[T], g: &[T], o: &mut [T]) -> bool);
    #[cfg(target_arch = "x86_64")]
    if use_avx2_f32::<T, A>() {
        let (pos, gt) = (as_f32(pos), as_f32(gt));
        return for_samples(as_f32_mut(out), 1, 2 * ss, |i, o| unsafe {
            avx2::mpjpe_sample(&pos[i * ss..(i + 1) * ss], &gt[i * ss..(i + 1) * ss], o)
        });
    }
    for_samples(out, 1, 2 * ss, |i, o| body(&pos[i * ss..(i + 1) * ss], &gt[i * ss..(i + 1) * ss], o))
}

/// MPJPE per sample: mean over frames and joints of the L2 error. NaN/inf
/// in `pos` or `gt` is an error.
pub fn mpjpe<T: Flt>(pos: &[T], gt: &[T], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    if t * j == 0 {
        return Err(CoreError::Shape("pos".into(), "need T >= 1 and J >= 1".into()));
    }
    if n == 0 {
        return Ok(());
    }
    let ss = t * j * 3;
    if mpjpe_pass::<T, T>(pos, gt, ss, out) {
        return Ok(());
    }
    if !all_finite(pos) {
        return Err(nonfinite("pos"));
    }
    if !all_finite(gt) {
        return Err(nonfinite("gt_pos"));
    }
    if T::NARROW {
        mpjpe_pass::<T, f64>(pos, gt, ss, out);
    }
    Ok(())
}

/// How many keys ahead (in the flat key list) the keyframe-error loop
/// prefetches rows: one key is ~10 cache lines (two rows of `j * 3` values).
const KPE_AHEAD: usize = 16;

/// The keyframes of each sample: one list shared by all samples, or per
/// sample lists (`keys[starts[i]..starts[i + 1]]`). Ascending, no
/// duplicates, non-empty, in range (checked by the public functions).
#[derive(Clone, Copy)]
pub(crate) enum KeySet<'a> {
    Shared { keys: &'a [u32], n: usize },
    Lists { keys: &'a [u32], starts: &'a [usize] },
}

impl<'a> KeySet<'a> {
    #[inline(always)]
    fn of(&self, i: usize) -> &'a [u32] {
        match *self {
            KeySet::Shared { keys, .. } => keys,
            KeySet::Lists { keys, starts } => &keys[starts[i]..starts[i + 1]],
        }
    }

    fn samples(&self) -> usize {
        match *self {
            KeySet::Shared { n, .. } => n,
            KeySet::Lists { starts, .. } => starts.len() - 1,
        }
    }

    fn total(&self) -> usize {
        match *self {
            KeySet::Shared { keys, n } => keys.len() * n,
            KeySet::Lists { keys, .. } => keys.len(),
        }
    }

    fn max_key(&self) -> usize {
        match *self {
            KeySet::Shared { keys, .. } | KeySet::Lists { keys, .. } => keys.iter().copied().max().unwrap_or(0) as usize,
        }
    }
}

/// Prefetch cursor of the keyframe-error loop over samples `lo..hi`: the
/// next (sample, key) to prefetch, [`KPE_AHEAD`] keys ahead of the loop.
struct KeyPrefetch<'a> {
    ks: &'a KeySet<'a>,
    sample: usize,
    key: usize,
    hi: usize,
    primed: bool,
}

impl<'a> KeyPrefetch<'a> {
    #[inline(always)]
    fn new(ks: &'a KeySet<'a>, lo: usize, hi: usize) -> Self {
        KeyPrefetch { ks, sample: lo, key: 0, hi, primed: false }
    }

    /// Prefetches the rows of the next key (the first call: of the next
    /// `KPE_AHEAD + 1` keys).
    #[inline(always)]
    fn ahead<T>(&mut self, p: &[T], g: &[T], ss: usize, fs: usize) {
        let todo = if self.primed { 1 } else { KPE_AHEAD + 1 };
        self.primed = true;
        for _ in 0..todo {
            if self.sample >= self.hi {
                return;
            }
            let keys = self.ks.of(self.sample);
            let off = self.sample * ss + keys[self.key] as usize * fs;
            prefetch_row(p, off, fs);
            prefetch_row(g, off, fs);
            self.key += 1;
            if self.key == keys.len() {
                self.key = 0;
                self.sample += 1;
            }
        }
    }
}

/// Prefetches the cache lines of `x[off..off + len]` (no access is made).
#[inline(always)]
fn prefetch_row<T>(x: &[T], off: usize, len: usize) {
    let bytes = len * std::mem::size_of::<T>();
    let b = x.as_ptr().wrapping_add(off) as *const u8;
    let mut k = 0;
    while k < bytes {
        prefetch(b.wrapping_add(k));
        k += 64;
    }
    prefetch(b.wrapping_add(bytes - 1));
}

/// Keyframe error of samples `lo..hi` into `o` (`hi - lo` values): per
/// sample the sum over its keys of the per-joint L2 errors, divided by
/// (keys * joints), i.e. the mean over the keys of the mean over the
/// joints. Rows are prefetched [`KPE_AHEAD`] keys ahead. Returns "finite".
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn kpe_range<T: Flt, A: Flt>(p: &[T], g: &[T], ks: &KeySet<'_>, lo: usize, hi: usize, ss: usize, fs: usize, o: &mut [T]) -> bool {
    let mut pf = KeyPrefetch::new(ks, lo, hi);
    let j = fs / 3;
    let mut ok = true;
    for i in lo..hi {
        let mut acc = 0.0f64;
        let keys = ks.of(i);
        for &k in keys {
            pf.ahead(p, g, ss, fs);
            let off = i * ss + k as usize * fs;
            acc += l2_sum::<T, A>(&p[off..off + fs], &g[off..off + fs]);
        }
        o[i - lo] = T::from_f64(acc / (keys.len() * j) as f64);
        ok &= acc.is_finite();
    }
    ok
}

fn kpe_pass<T: Flt, A: Flt>(pos: &[T], gt: &[T], ks: &KeySet<'_>, t: usize, fs: usize, out: &mut [T]) -> bool {
    #[allow(clippy::type_complexity)]
    let body = dispatch!(kpe_range, kpe_range_avx2, <T, A>,
        (p: &[T], g: &[T], ks: &KeySet<'_>, lo: usize, hi: usize, ss: usize, fs: usize, o: &mut [T]) -> bool);
    let n = out.len();
    let ss = t * fs;
    let per = (2 * ks.total() * fs / n.max(1)).max(1);
    #[cfg(target_arch = "x86_64")]
    if use_avx2_f32::<T, A>() {
        let (pos, gt) = (as_f32(pos), as_f32(gt));
        // SAFETY: use_avx2_f32 checked the CPU.
        return for_sample_ranges(as_f32_mut(out), 1, per, 1, |lo, hi, o| unsafe { avx2::kpe_range(pos, gt, ks, lo, hi, ss, fs, o) });
    }
    for_sample_ranges(out, 1, per, 1, |lo, hi, o| body(pos, gt, ks, lo, hi, ss, fs, o))
}

/// Keyframe error per sample: `mask` is `n * T` (nonzero = keyframe); each
/// sample needs at least one keyframe. Only keyframes are read (and checked
/// for NaN/inf). Same as [`keyframe_error_keys`] with the mask's frames.
pub fn keyframe_error<T: Flt>(pos: &[T], gt: &[T], mask: &[u8], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("key_frames", mask.len(), n * t, "(B, T) mask")?;
    check_len("out", out.len(), n, "(B,)")?;
    if j == 0 {
        return Err(CoreError::Shape("pos".into(), "need at least one joint".into()));
    }
    if n == 0 {
        return Ok(());
    }
    let (keys, starts) = keys_from_mask(mask, n, t);
    keyframe_error_keys(pos, gt, &keys, &starts, n, t, j, out)
}

/// Keyframes of a `n * T` mask (nonzero = keyframe): the frame indices of
/// sample `i`, ascending, are `keys[starts[i]..starts[i + 1]]`.
pub fn keys_from_mask(mask: &[u8], n: usize, t: usize) -> (Vec<u32>, Vec<usize>) {
    let mut keys = Vec::new();
    let mut starts = Vec::with_capacity(n + 1);
    starts.push(0);
    for row in mask.chunks_exact(t.max(1)).take(n) {
        let mut f = 0;
        for c in row.chunks(8) {
            // skip 8 empty frames at once
            if c.len() == 8 && u64::from_ne_bytes(c.try_into().unwrap_or([0; 8])) == 0 {
                f += 8;
                continue;
            }
            for &m in c {
                if m != 0 {
                    keys.push(f as u32);
                }
                f += 1;
            }
        }
        starts.push(keys.len());
    }
    starts.resize(n + 1, keys.len());
    (keys, starts)
}

/// Keyframes from integer indices: `idx` is `(k,)` shared by the `n` samples
/// (`shared`) or `(n, k)` per sample. Indices must lie in `[0, t)` (else
/// `Value("key_frames", "indices must be in [0, t), got range [min, max]")`);
/// duplicates count once. Layout as [`keys_from_mask`] (ascending).
pub fn keys_from_indices(idx: &[i64], n: usize, k: usize, shared: bool, t: usize) -> Result<(Vec<u32>, Vec<usize>)> {
    check_len("key_frames", idx.len(), if shared { k } else { n * k }, if shared { "(K,)" } else { "(B, K)" })?;
    if n == 0 {
        return Ok((Vec::new(), vec![0]));
    }
    if let (Some(&lo), Some(&hi)) = (idx.iter().min(), idx.iter().max()) {
        if lo < 0 || hi >= t as i64 {
            return Err(CoreError::Value("key_frames".into(), format!("indices must be in [0, {t}), got range [{lo}, {hi}]")));
        }
    }
    let row = |r: &[i64]| -> Vec<u32> {
        let mut v: Vec<u32> = r.iter().map(|&x| x as u32).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let mut keys = Vec::new();
    let mut starts = Vec::with_capacity(n + 1);
    starts.push(0);
    if shared {
        let r = row(idx);
        keys.reserve(r.len() * n);
        for _ in 0..n {
            keys.extend_from_slice(&r);
            starts.push(keys.len());
        }
    } else {
        for r in idx.chunks_exact(k.max(1)).take(if k == 0 { 0 } else { n }) {
            keys.extend(row(r));
            starts.push(keys.len());
        }
        starts.resize(n + 1, keys.len());
    }
    Ok((keys, starts))
}

/// Keyframe error per sample from keyframe lists (`keys[starts[i]..starts[i + 1]]`
/// are sample `i`'s frames, ascending, no duplicates, as [`keys_from_mask`]
/// / [`keys_from_indices`] make them). Each sample needs at least one
/// keyframe. Only keyframes are read (and checked for NaN/inf); the next
/// sample's keyframes are prefetched while one is computed.
#[allow(clippy::too_many_arguments)]
pub fn keyframe_error_keys<T: Flt>(
    pos: &[T],
    gt: &[T],
    keys: &[u32],
    starts: &[usize],
    n: usize,
    t: usize,
    j: usize,
    out: &mut [T],
) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    check_len("key_frames", starts.len(), n + 1, "n + 1 sample offsets")?;
    if j == 0 {
        return Err(CoreError::Shape("pos".into(), "need at least one joint".into()));
    }
    if starts.windows(2).any(|w| w[0] > w[1]) || starts[n] != keys.len() || starts[0] != 0 {
        return Err(CoreError::Value("key_frames".into(), "sample offsets must be ascending from 0 to the number of keys".into()));
    }
    if let Some(b) = starts.windows(2).position(|w| w[0] == w[1]) {
        return Err(CoreError::Value("key_frames".into(), format!("sample {b} has no keyframes")));
    }
    if let Some(&k) = keys.iter().find(|&&k| k as usize >= t) {
        return Err(CoreError::Value("key_frames".into(), format!("frame {k} out of range [0, {t})")));
    }
    if n == 0 {
        return Ok(());
    }
    kpe_run(pos, gt, &KeySet::Lists { keys, starts }, t, j, out)
}

/// Keyframe error per sample with the frame indices `key_frames` shared by
/// all `n` samples (any order, duplicates count once; in `[0, t)`, else
/// `Value("key_frames", "indices must be in [0, t), got range [min, max]")`
/// as [`keys_from_indices`]). Only keyframes are read (and checked for
/// NaN/inf). Same numbers as [`keyframe_error_keys`] with the list repeated.
#[allow(clippy::too_many_arguments)]
pub fn keyframe_error_shared<T: Flt>(pos: &[T], gt: &[T], key_frames: &[i64], n: usize, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("gt_pos", gt.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    if j == 0 {
        return Err(CoreError::Shape("pos".into(), "need at least one joint".into()));
    }
    if n == 0 {
        return Ok(());
    }
    let (keys, _) = keys_from_indices(key_frames, 1, key_frames.len(), true, t)?;
    if keys.is_empty() {
        return Err(CoreError::Value("key_frames".into(), "sample 0 has no keyframes".into()));
    }
    kpe_run(pos, gt, &KeySet::Shared { keys: &keys, n }, t, j, out)
}

/// The checked keyframe-error call: fast pass, then on a non-finite sum the
/// NaN scan of the keyframes (naming the argument) or the f64 redo.
fn kpe_run<T: Flt>(pos: &[T], gt: &[T], ks: &KeySet<'_>, t: usize, j: usize, out: &mut [T]) -> Result<()> {
    let n = ks.samples();
    let fs = j * 3;
    if kpe_pass::<T, T>(pos, gt, ks, t, fs, out) {
        return Ok(());
    }
    let ss = t * fs;
    let keyed = |x: &[T]| {
        (0..n).all(|i| {
            ks.of(i).iter().all(|&k| {
                let o = i * ss + k as usize * fs;
                x[o..o + fs].iter().all(|v| v.is_finite())
            })
        })
    };
    if !keyed(pos) {
        return Err(nonfinite("pos"));
    }
    if !keyed(gt) {
        return Err(nonfinite("gt_pos"));
    }
    if T::NARROW {
        kpe_pass::<T, f64>(pos, gt, ks, t, fs, out);
    }
    Ok(())
}

// ---------------------------------------------------------------- skating

/// Parameters of the foot-skating ratio.
#[derive(Clone, Debug, PartialEq)]
pub struct SkateParams {
    pub fps: f64,
    pub height_threshold: f64,
    pub velocity_threshold: f64,
    /// `true`: a frame skates when ALL feet skate; `false`: when ANY does.
    pub all_feet: bool,
    /// Uniform moving-average window over the speed (scipy
    /// `uniform_filter1d(mode="constant")`); `None` disables it.
    pub avg_window: Option<usize>,
    pub up_axis: usize,
}

/// scipy `uniform_filter1d(v, w, mode="constant")` of one line, as the SUM of
/// each window (divide by `w` for the mean), with scipy's own running sum,
/// so that `sums[f] / w` is bit-for-bit scipy's output: over the zero-padded
/// line `x = [0; w/2] ++ v ++ [0; w - w/2 - 1]`, `s = x[0] + .. + x[w-1]`
/// (left to right, from 0), then `s += x[f + w - 1] - x[f - 1]` per frame.
/// `padded` is that padded line (`m + w - 1` values), `sums` gets `m`.
/// O(m), whatever `w` (also when `w > m`).
pub fn window_sums(padded: &[f64], w: usize, sums: &mut [f64]) {
    let m = sums.len();
    if m == 0 {
        return;
    }
    assert!(w >= 1 && padded.len() == m + w - 1, "padded line must have m + w - 1 values");
    let mut s = 0.0f64;
    for &x in &padded[..w] {
        s += x;
    }
    sums[0] = s;
    let (head, tail) = (&padded[..m - 1], &padded[w..]);
    for ((o, &old), &new) in sums[1..].iter_mut().zip(head).zip(tail) {
        s += new - old;
        *o = s;
    }
}

/// [`window_sums`] of two lines at once (same results bit for bit; the two
/// serial chains overlap).
#[inline(always)]
fn window_sums2(pa: &[f64], pb: &[f64], w: usize, sa: &mut [f64], sb: &mut [f64]) {
    let m = sa.len();
    if m == 0 {
        return;
    }
    assert!(w >= 1 && pa.len() == m + w - 1 && pb.len() == m + w - 1 && sb.len() == m);
    let (mut x, mut y) = (0.0f64, 0.0f64);
    for k in 0..w {
        x += pa[k];
        y += pb[k];
    }
    sa[0] = x;
    sb[0] = y;
    for f in 1..m {
        x += pa[f + w - 1] - pa[f - 1];
        y += pb[f + w - 1] - pb[f - 1];
        sa[f] = x;
        sb[f] = y;
    }
}

/// Cost weight of a value read by the skating kernel (see [`par_samples`]):
/// per value of the feet, the gather, f64 square root and window pass cost
/// ~4x a streaming kernel's (B=256, T=128, 2 feet: ~0.12 ms on one thread,
/// so a helper pays when it starts within ~50 us).
const SKATE_COST: usize = 4;

/// How many frames ahead the skating gather prefetches.
const PREFETCH_FRAMES: usize = 16;

/// Per-worker scratch of the skating kernel (one sample at a time).
struct SkateScratch {
    /// gathered foot coordinates, foot-major: `[foot][axis a | axis b | up][frame]`
    xyz: Vec<f64>,
    /// zero-padded speeds, per foot (`m + w - 1` each)
    v: Vec<f64>,
    /// window sums of two feet
    sums: Vec<f64>,
    /// per-foot skating flags (`m` each)
    sk: Vec<u8>,
    acc: Vec<u8>,
}

impl SkateScratch {
    fn new(nf: usize, t: usize, w: usize) -> Self {
        let m = t - 1;
        SkateScratch { xyz: vec![0.0; nf * 3 * t], v: vec![0.0; nf * (m + w - 1)], sums: vec![0.0; 2 * m], sk: vec![0; nf * m], acc: vec![0; m] }
    }
}

/// Issues a prefetch of the cache line at `p` (any address: no access is made).
#[inline(always)]
fn prefetch<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: prefetch never faults, whatever the address; SSE is baseline on x86_64.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p as *const i8)
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// One sample of foot skating; returns "the foot joints are finite".
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn skate_sample<T: Flt>(s: &[T], t: usize, fs: usize, feet: &[usize], axes: [usize; 3], p: &SkateParams, sc: &mut SkateScratch) -> f64 {
    let m = t - 1;
    let nf = feet.len();
    let xyz = &mut sc.xyz[..nf * 3 * t];
    // 1. gather the feet into contiguous f64 lines (foot by foot: the second
    //    foot's reads hit the cache lines the first one brought in)
    assert!(s.len() >= t * fs && feet.iter().all(|&f| f * 3 + 3 <= fs) && xyz.len() == nf * 3 * t);
    // first foot to the last value of the last foot (the second prefetch)
    let span = feet.iter().map(|&f| f * 3 + 2).max().unwrap_or(0).saturating_sub(feet[0] * 3);
    for (k, &foot) in feet.iter().enumerate() {
        let (ga, rest) = xyz[k * 3 * t..(k + 1) * 3 * t].split_at_mut(t);
        let (gb, gh) = rest.split_at_mut(t);
        let base = s.as_ptr().wrapping_add(foot * 3);
        for f in 0..t {
            let q = base.wrapping_add(f * fs);
            if k == 0 {
                // DRAM latency is many frames of work: run well ahead (past the
                // sample's end into the next one, which follows it in memory)
                prefetch(q.wrapping_add(PREFETCH_FRAMES * fs));
                prefetch(q.wrapping_add(PREFETCH_FRAMES * fs + span));
            }
            // SAFETY: f < t and foot * 3 + 3 <= fs, so q..q+3 lies in s (asserted above)
            unsafe {
                ga[f] = (*q.add(axes[0])).to_f64();
                gb[f] = (*q.add(axes[1])).to_f64();
                gh[f] = (*q.add(axes[2])).to_f64();
            }
        }
    }
    let bad = xyz.iter().fold(false, |bad, v| bad | !v.is_finite());
    let (hthr, vthr, fps) = (p.height_threshold, p.velocity_threshold, p.fps);
    let w = p.avg_window.unwrap_or(1);
    let left = if p.avg_window.is_some() { w / 2 } else { 0 };
    let pl = m + w - 1;
    let (v, sums, sk, acc) = (&mut sc.v[..nf * pl], &mut sc.sums[..2 * m], &mut sc.sk[..nf * m], &mut sc.acc[..m]);
    for ((fx, vk), sk) in xyz.chunks_exact(3 * t).zip(v.chunks_exact_mut(pl)).zip(sk.chunks_exact_mut(m)) {
        let (a, rest) = fx.split_at(t);
        let (b, h) = rest.split_at(t);
        // 2. speed v[f] = |horizontal(p[f+1] - p[f])| * fps (as numpy's
        //    linalg.norm over 2 values: sqrt(dx^2 + dz^2)), into the padded line
        let vl = &mut vk[left..left + m];
        for f in 0..m {
            let dx = a[f + 1] - a[f];
            let dz = b[f + 1] - b[f];
            vl[f] = (dx * dx + dz * dz).sqrt() * fps;
        }
        // 3. contact (h[f] and h[f+1] below H) and fast
        for f in 0..m {
            sk[f] = ((h[f] < hthr) & (h[f + 1] < hthr) & (vl[f] > vthr)) as u8;
        }
    }
    // 4. windowed mean speed above V too; two feet at a time (two
    //    independent running-sum chains overlap in the pipeline)
    if p.avg_window.is_some() {
        let wf = w as f64;
        let (s0, s1) = sums.split_at_mut(m);
        let mut k = 0;
        while k < nf {
            if k + 1 < nf {
                window_sums2(&v[k * pl..(k + 1) * pl], &v[(k + 1) * pl..(k + 2) * pl], w, s0, s1);
            } else {
                window_sums(&v[k * pl..(k + 1) * pl], w, s0);
            }
            for (q, sq) in [(k, &*s0), (k + 1, &*s1)] {
                if q < nf {
                    for (x, &s) in sk[q * m..(q + 1) * m].iter_mut().zip(sq.iter()) {
                        *x &= (s / wf > vthr) as u8;
                    }
                }
            }
            k += 2;
        }
    }
    // 5. all / any over the feet
    acc.copy_from_slice(&sk[..m]);
    for skk in sk.chunks_exact(m).skip(1) {
        if p.all_feet {
            acc.iter_mut().zip(skk.iter()).for_each(|(x, y)| *x &= *y);
        } else {
            acc.iter_mut().zip(skk.iter()).for_each(|(x, y)| *x |= *y);
        }
    }
    let count: u32 = acc.iter().map(|&x| x as u32).sum();
    if bad {
        f64::NAN
    } else {
        count as f64 / m as f64
    }
}

/// Foot skating four samples at a time ([`skate4`], AVX2), in tasks of
/// groups; a group whose check sum is not finite is redone per sample with
/// `one` (the per-sample kernel, which tells NaN/inf input from overflow).
/// Returns "the foot values are finite".
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn skate_groups<T: Flt>(
    pos: &[T],
    n: usize,
    t: usize,
    fs: usize,
    feet: &[usize],
    axes: [usize; 3],
    p: &SkateParams,
    out: &mut [T],
    one: &(dyn Fn(&mut T, &[T], &mut SkateScratch) -> bool + Sync),
) -> bool {
    let ss = t * fs;
    let w = p.avg_window.unwrap_or(1);
    let th = skate4::Thresholds::new(p);
    let groups = n.div_ceil(4);
    let ptr = OutPtr(out.as_mut_ptr());
    // tasks of ~8 samples (~5 us): the helper joins 40-100 us into a
    // ~0.15 ms call, so the last tasks must be small to split evenly
    par_samples_sized(groups, 4 * t * feet.len() * 3, SKATE_COST, TASK_MIN_VALUES / 4, |lo, hi| {
        skate4::Scratch4::with(t, w, |sc| skate_group_range(pos, lo, hi, n, ss, t, fs, feet, axes, p, &th, sc, &ptr, one))
    })
}

/// [`skate_groups`]' task: groups `lo..hi` of four samples.
#[allow(clippy::too_many_arguments)]
fn skate_group_range<T: Flt>(
    pos: &[T],
    lo: usize,
    hi: usize,
    n: usize,
    ss: usize,
    t: usize,
    fs: usize,
    feet: &[usize],
    axes: [usize; 3],
    p: &SkateParams,
    th: &skate4::Thresholds,
    sc: &mut skate4::Scratch4,
    ptr: &OutPtr<T>,
    one: &(dyn Fn(&mut T, &[T], &mut SkateScratch) -> bool + Sync),
) -> bool {
    use std::any::TypeId;
    let w = p.avg_window.unwrap_or(1);
    let mut one_sc: Option<SkateScratch> = None;
    let mut ok = true;
    for gi in lo..hi {
        let s0 = gi * 4;
        let lanes = (n - s0).min(4);
        let base: [usize; 4] = std::array::from_fn(|l| (s0 + l.min(lanes - 1)) * ss);
        // SAFETY: AVX2 checked by the caller; samples and feet in range (checked by foot_skating)
        let (r, fin) = unsafe {
            macro_rules! go {
                ($t:ty, $x:expr) => {
                    match (axes, p.avg_window.is_some()) {
                        ([1, 2, 0], true) => skate4::skate4::<$t, 1, 2, 0, true>($x, base, t, fs, feet, p, th, sc),
                        ([1, 2, 0], false) => skate4::skate4::<$t, 1, 2, 0, false>($x, base, t, fs, feet, p, th, sc),
                        ([0, 2, 1], true) => skate4::skate4::<$t, 0, 2, 1, true>($x, base, t, fs, feet, p, th, sc),
                        ([0, 2, 1], false) => skate4::skate4::<$t, 0, 2, 1, false>($x, base, t, fs, feet, p, th, sc),
                        (_, true) => skate4::skate4::<$t, 0, 1, 2, true>($x, base, t, fs, feet, p, th, sc),
                        (_, false) => skate4::skate4::<$t, 0, 1, 2, false>($x, base, t, fs, feet, p, th, sc),
                    }
                };
            }
            if TypeId::of::<T>() == TypeId::of::<f32>() {
                go!(f32, as_f32(pos))
            } else {
                go!(f64, as_f64(pos))
            }
        };
        // SAFETY: groups of par_samples are disjoint, so are their samples
        let o = unsafe { ptr.slice(s0, lanes) };
        if fin {
            for (x, &v) in o.iter_mut().zip(&r) {
                *x = T::from_f64(v);
            }
        } else {
            let sc1 = one_sc.get_or_insert_with(|| SkateScratch::new(feet.len(), t, w));
            for (l, x) in o.iter_mut().enumerate() {
                let s = (s0 + l) * ss;
                ok &= one(x, &pos[s..s + ss], sc1);
            }
        }
    }
    ok
}

/// Foot-skating ratio per sample (`out` is `n`), needs `t >= 2`.
///
/// For each foot: `v[t] = |horizontal(p[t+1] - p[t])| * fps` (the two axes
/// other than `up_axis`), `contact[t] = h[t] < H && h[t+1] < H`,
/// `skate[t] = contact && v > V && (avg_window is None || vbar > V)`, where
/// `vbar` is scipy's `uniform_filter1d(v, avg_window, mode="constant")`,
/// bit for bit (same running sum, see [`window_sums`]; O(T) per foot). A
/// frame skates when all (or any) feet skate; ratio = skating frames / (T - 1).
///
/// Only the foot joints are read (gathered per sample into a small
/// contiguous buffer, one pass over the frames) and checked for NaN/inf.
/// Arithmetic is f64 (also for f32 input).
pub fn foot_skating<T: Flt>(
    pos: &[T],
    n: usize,
    t: usize,
    j: usize,
    feet: &[usize],
    p: &SkateParams,
    out: &mut [T],
) -> Result<()> {
    if t < 2 {
        return Err(CoreError::Shape("pos".into(), format!("need T >= 2 frames, got {t}")));
    }
    check_len("pos", pos.len(), n * t * j * 3, "(B, T, J, 3)")?;
    check_len("out", out.len(), n, "(B,)")?;
    if p.up_axis > 2 {
        return Err(CoreError::Value("up_axis".into(), format!("must be 0, 1 or 2, got {}", p.up_axis)));
    }
    if feet.is_empty() {
        return Err(CoreError::Value("feet".into(), "need at least one foot joint".into()));
    }
    if let Some(&f) = feet.iter().find(|&&f| f >= j) {
        return Err(CoreError::Value("feet".into(), format!("joint {f} out of range [0, {j})")));
    }
    if let Some(0) = p.avg_window {
        return Err(CoreError::Value("avg_window".into(), "must be >= 1 or None".into()));
    }
    if n == 0 {
        return Ok(());
    }
    let axes = match p.up_axis {
        0 => [1, 2, 0],
        1 => [0, 2, 1],
        _ => [0, 1, 2],
    };
    let fs = j * 3;
    let ss = t * fs;
    let w = p.avg_window.unwrap_or(1);
    let nf = feet.len();
    let body = dispatch!(skate_sample, skate_sample_avx2, <T>,
        (s: &[T], t: usize, fs: usize, feet: &[usize], axes: [usize; 3], p: &SkateParams, sc: &mut SkateScratch) -> f64);
    let run = |o: &mut T, s: &[T], sc: &mut SkateScratch| -> bool {
        let r = body(s, t, fs, feet, axes, p, sc);
        *o = T::from_f64(r);
        !r.is_nan()
    };
    // values read per sample: the feet's xyz (about one cache line per frame)
    let per = t * nf * 3;
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        let finite = skate_groups(pos, n, t, fs, feet, axes, p, out, &|o: &mut T, s: &[T], sc: &mut SkateScratch| run(o, s, sc));
        if !finite {
            return Err(nonfinite("pos"));
        }
        return Ok(());
    }
    let finite = for_sample_ranges(out, 1, per, SKATE_COST, |lo, hi, o| {
        let mut sc = SkateScratch::new(nf, t, w);
        o.iter_mut().zip(pos[lo * ss..hi * ss].chunks_exact(ss)).fold(true, |ok, (o, s)| run(o, s, &mut sc) & ok)
    });
    if !finite {
        return Err(nonfinite("pos"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jerk_of_cubic_is_constant() {
        // x = f^3 -> third difference = 6
        let t = 7;
        let pos: Vec<f64> = (0..t).flat_map(|f| [(f * f * f) as f64, 0.0, 0.0]).collect();
        let mut out = vec![0.0; t - 3];
        jerk(&pos, 1, t, 1, &mut out).unwrap();
        assert!(out.iter().all(|&v| (v - 6.0).abs() < 1e-9));
        assert!(jerk(&pos[..9], 1, 3, 1, &mut out).is_err());
    }

    fn params(all: bool, avg: Option<usize>) -> SkateParams {
        SkateParams { fps: 20.0, height_threshold: 0.05, velocity_threshold: 0.5, all_feet: all, avg_window: avg, up_axis: 1 }
    }

    #[test]
    fn skating_counts_sliding_grounded_foot() {
        // two feet; foot 0 slides on the ground at 1 m/s, foot 1 static high
        let t = 11;
        let mut pos = vec![0.0; t * 2 * 3];
        for f in 0..t {
            pos[f * 6] = f as f64 * 0.05; // 0.05 m/frame * 20 fps = 1 m/s
            pos[f * 6 + 4] = 1.0;
        }
        let mut out = vec![0.0];
        foot_skating(&pos, 1, t, 2, &[0, 1], &params(false, None), &mut out).unwrap();
        assert_eq!(out[0], 1.0);
        foot_skating(&pos, 1, t, 2, &[0, 1], &params(true, None), &mut out).unwrap();
        assert_eq!(out[0], 0.0);
        // with a 5-frame zero-padded mean, the edges fall to 0.6 m/s: still > 0.5
        foot_skating(&pos, 1, t, 2, &[0], &params(false, Some(5)), &mut out).unwrap();
        assert_eq!(out[0], 1.0);
        assert!(foot_skating(&pos, 1, t, 2, &[2], &params(false, None), &mut out).is_err());
    }

    /// Deterministic pseudo-random positions.
    fn noise(len: usize, seed: u64) -> Vec<f64> {
        let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.0
            })
            .collect()
    }

    #[test]
    fn f32_fast_paths_agree_with_f64() {
        // joint counts around the 8-joint SIMD groups; n large enough to go parallel
        for &j in &[1usize, 2, 7, 8, 9, 16, 22, 24, 25] {
            let (n, t) = (if j == 22 { 64 } else { 3 }, 9);
            let p64 = noise(n * t * j * 3, j as u64);
            let g64: Vec<f64> = noise(n * t * j * 3, 99 + j as u64).iter().zip(&p64).map(|(a, b)| a * 0.1 + b).collect();
            let p32: Vec<f32> = p64.iter().map(|&v| v as f32).collect();
            let g32: Vec<f32> = g64.iter().map(|&v| v as f32).collect();
            // reference in f64 on the f32-rounded values
            let (pr, gr): (Vec<f64>, Vec<f64>) = (p32.iter().map(|&v| v as f64).collect(), g32.iter().map(|&v| v as f64).collect());
            let (mut a, mut b) = (vec![0.0f64; n * (t - 3)], vec![0.0f32; n * (t - 3)]);
            jerk(&pr, n, t, j, &mut a).unwrap();
            jerk(&p32, n, t, j, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - *y as f64).abs() <= 1e-5 * x.abs().max(1.0), "jerk j={j}: {x} vs {y}");
            }
            let (mut a, mut b) = (vec![0.0f64; n], vec![0.0f32; n]);
            mpjpe(&pr, &gr, n, t, j, &mut a).unwrap();
            mpjpe(&p32, &g32, n, t, j, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - *y as f64).abs() <= 1e-5 * x.abs(), "mpjpe j={j}: {x} vs {y}");
            }
            let mask: Vec<u8> = (0..n * t).map(|i| (i % 3 == 0) as u8).collect();
            keyframe_error(&pr, &gr, &mask, n, t, j, &mut a).unwrap();
            keyframe_error(&p32, &g32, &mask, n, t, j, &mut b).unwrap();
            for (x, y) in a.iter().zip(&b) {
                assert!((x - *y as f64).abs() <= 1e-5 * x.abs(), "kpe j={j}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn jerk_avx2_columns_match_f64() {
        // column groups (the last one overlapping), frame blocks of
        // avx2::JERK_BLOCK, the running differences across blocks: vs the
        // generic f64 jerk of the same f32 values
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            for j in (8usize..=26).chain([31, 40]) {
                for t in [4usize, 5, 6, 34, 35, 36, 67, 128] {
                    let p: Vec<f32> = noise(t * j * 3, (j * 1000 + t) as u64).iter().map(|&v| (v * 3.0) as f32).collect();
                    let p64: Vec<f64> = p.iter().map(|&v| v as f64).collect();
                    let mut a = vec![0.0f64; t - 3];
                    let mut b = vec![0.0f32; t - 3];
                    // SAFETY: AVX2 checked above.
                    let mut cols = vec![unsafe { avx2::Col::zero() }; j.div_ceil(8)];
                    let mut m = vec![unsafe { std::arch::x86_64::_mm256_setzero_ps() }; avx2::JERK_BLOCK];
                    assert!(jerk_sample::<f64, f64>(&p64, j, &mut a));
                    // SAFETY: AVX2 checked above.
                    assert!(unsafe { avx2::jerk_sample(&p, j, &mut b, &mut cols, &mut m) });
                    for (f, (x, y)) in a.iter().zip(&b).enumerate() {
                        assert!((x - *y as f64).abs() <= 2e-6 * x.abs().max(1.0), "j={j} t={t} f={f}: {x} vs {y}");
                    }
                    // NaN anywhere is caught
                    for at in [0, p.len() / 2, p.len() - 1] {
                        let mut q = p.clone();
                        q[at] = f32::NAN;
                        // SAFETY: AVX2 checked above.
                        assert!(!unsafe { avx2::jerk_sample(&q, j, &mut b, &mut cols, &mut m) }, "NaN at {at}, j={j} t={t}");
                    }
                }
            }
        }
    }

    #[test]
    fn l2_avx2_matches_generic() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            for j in (1usize..=26).chain([32, 33, 39, 40, 47]) {
                let len = 5 * j * 3;
                let p: Vec<f32> = noise(len, j as u64).iter().map(|&v| v as f32).collect();
                let g: Vec<f32> = noise(len, 50 + j as u64).iter().map(|&v| v as f32).collect();
                for l in [j * 3, len] {
                    let want = l2_sum::<f32, f64>(&p[..l], &g[..l]);
                    // SAFETY: AVX2 checked above.
                    let got = unsafe { avx2::l2_sum(&p[..l], &g[..l]) };
                    assert!((want - got).abs() <= 1e-6 * want, "j={j} len={l}: {want} vs {got}");
                }
                // keyframe ranges: AVX2 vs generic
                let (n, t) = (3, 5);
                let (keys, starts) = keys_from_indices(&[4, 0, 2], n, 3, true, t).unwrap();
                let (mut a, mut b) = (vec![0.0f32; n], vec![0.0f32; n]);
                let fs = j * 3;
                let big_p: Vec<f32> = noise(n * t * fs, 7 + j as u64).iter().map(|&v| v as f32).collect();
                let big_g: Vec<f32> = noise(n * t * fs, 9 + j as u64).iter().map(|&v| v as f32).collect();
                let ks = KeySet::Lists { keys: &keys, starts: &starts };
                assert!(kpe_range::<f32, f64>(&big_p, &big_g, &ks, 0, n, t * fs, fs, &mut a));
                // SAFETY: AVX2 checked above.
                assert!(unsafe { avx2::kpe_range(&big_p, &big_g, &ks, 0, n, t * fs, fs, &mut b) });
                // the shared list gives the same numbers
                let mut c = vec![0.0f32; n];
                keyframe_error_shared(&big_p, &big_g, &[4, 0, 2, 2], n, t, j, &mut c).unwrap();
                let mut d = vec![0.0f32; n];
                keyframe_error_keys(&big_p, &big_g, &keys, &starts, n, t, j, &mut d).unwrap();
                assert_eq!(c, d);
                for (x, y) in a.iter().zip(&b) {
                    assert!((x - y).abs() <= 1e-6 * x.abs(), "kpe j={j}: {x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn parallel_calls_match_per_sample_calls() {
        // big enough for helper threads (when the pool has 2+): every sample
        // goes through the same per-sample code, so the numbers are identical
        let (n, t, j) = (700usize, 32usize, 22usize);
        assert!(n * t * j * 3 >= PAR_MIN_VALUES);
        let p: Vec<f32> = noise(n * t * j * 3, 3).iter().map(|&v| v as f32).collect();
        let g: Vec<f32> = noise(n * t * j * 3, 4).iter().map(|&v| v as f32).collect();
        let ss = t * j * 3;
        let mut jb = vec![0.0f32; n * (t - 3)];
        jerk(&p, n, t, j, &mut jb).unwrap();
        let mut mb = vec![0.0f32; n];
        mpjpe(&p, &g, n, t, j, &mut mb).unwrap();
        let sp = params(false, Some(5));
        let mut sb = vec![0.0f32; n];
        foot_skating(&p, n, t, j, &[10, 11], &sp, &mut sb).unwrap();
        for i in 0..n {
            let (pi, gi) = (&p[i * ss..(i + 1) * ss], &g[i * ss..(i + 1) * ss]);
            let mut o = vec![0.0f32; t - 3];
            jerk(pi, 1, t, j, &mut o).unwrap();
            assert_eq!(&jb[i * (t - 3)..(i + 1) * (t - 3)], &o[..]);
            let mut o = [0.0f32];
            mpjpe(pi, gi, 1, t, j, &mut o).unwrap();
            assert_eq!(mb[i], o[0]);
            foot_skating(pi, 1, t, j, &[10, 11], &sp, &mut o).unwrap();
            assert_eq!(sb[i], o[0]);
        }
        // NaN in the last sample (handled by whichever thread takes it)
        let mut q = p.clone();
        *q.last_mut().unwrap() = f32::NAN;
        assert!(matches!(jerk(&q, n, t, j, &mut jb), Err(CoreError::Value(a, _)) if a == "pos"));
        assert!(matches!(mpjpe(&p, &q, n, t, j, &mut mb), Err(CoreError::Value(a, _)) if a == "gt_pos"));
    }

    #[test]
    fn skate_groups_match_the_per_sample_kernel() {
        // the four-sample AVX2 kernel vs skate_sample on every sample: same
        // ratios (bits), f32 and f64, every up axis, windows longer than the
        // line, all / any, a last group with fewer than 4 samples, 1 to 9
        // feet (one pass per 4 feet: the later passes merge their flags)
        let (n, j) = (7usize, 5usize);
        let feet_lists: [&[usize]; 4] = [&[4, 1], &[2], &[0, 1, 2, 3, 4], &[4, 3, 2, 1, 0, 1, 2, 3, 4]];
        for (t, feet) in [2usize, 3, 6, 40].into_iter().flat_map(|t| feet_lists.map(|f| (t, f))) {
            let p64: Vec<f64> = noise(n * t * j * 3, t as u64).iter().map(|x| x * 0.08).collect();
            let p32: Vec<f32> = p64.iter().map(|&v| v as f32).collect();
            for up in 0..3 {
                for avg in [None, Some(1), Some(2), Some(5), Some(9)] {
                    for all in [false, true] {
                        let sp = SkateParams { fps: 20.0, height_threshold: 0.03, velocity_threshold: 0.4, all_feet: all, avg_window: avg, up_axis: up };
                        let axes = match up {
                            0 => [1, 2, 0],
                            1 => [0, 2, 1],
                            _ => [0, 1, 2],
                        };
                        let (mut a, mut b) = (vec![0.0f64; n], vec![0.0f32; n]);
                        foot_skating(&p64, n, t, j, feet, &sp, &mut a).unwrap();
                        foot_skating(&p32, n, t, j, feet, &sp, &mut b).unwrap();
                        let ss = t * j * 3;
                        let mut sc = SkateScratch::new(feet.len(), t, avg.unwrap_or(1));
                        for i in 0..n {
                            let want = skate_sample(&p64[i * ss..(i + 1) * ss], t, j * 3, feet, axes, &sp, &mut sc);
                            assert_eq!(a[i], want, "f64 t={t} feet={feet:?} up={up} avg={avg:?} all={all} i={i}");
                            let want = skate_sample(&p32[i * ss..(i + 1) * ss], t, j * 3, feet, axes, &sp, &mut sc);
                            assert_eq!(b[i], want as f32, "f32 t={t} feet={feet:?} up={up} avg={avg:?} all={all} i={i}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn nan_is_reported_with_the_argument_name() {
        let (n, t, j) = (2, 6, 9);
        let p = noise(n * t * j * 3, 1);
        for &at in &[0usize, 7 * 3 + 1, p.len() - 1] {
            for bad in [f64::NAN, f64::INFINITY] {
                let mut q = p.clone();
                q[at] = bad;
                let q32: Vec<f32> = q.iter().map(|&v| v as f32).collect();
                let mut o = vec![0.0; n * (t - 3)];
                let mut o32 = vec![0.0f32; n * (t - 3)];
                assert!(matches!(jerk(&q, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "pos"));
                assert!(matches!(jerk(&q32, n, t, j, &mut o32), Err(CoreError::Value(a, _)) if a == "pos"));
                let mut o = vec![0.0; n];
                assert!(matches!(mpjpe(&p, &q, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "gt_pos"));
                assert!(matches!(mpjpe(&q, &p, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "pos"));
                let all = vec![1u8; n * t];
                assert!(matches!(keyframe_error(&p, &q, &all, n, t, j, &mut o), Err(CoreError::Value(a, _)) if a == "gt_pos"));
            }
        }
        // keyframe error reads only keyframes: NaN in frame 1 of sample 0 is not read
        let mut q = p.clone();
        q[j * 3] = f64::NAN;
        let mut mask = vec![0u8; n * t];
        mask[0] = 1;
        mask[t] = 1;
        let mut o = vec![0.0; n];
        keyframe_error(&p, &q, &mask, n, t, j, &mut o).unwrap();
        // foot skating reads only the feet
        let sp = params(false, Some(3));
        foot_skating(&q, n, t, j, &[1, 2], &sp, &mut o).unwrap();
        assert!(matches!(foot_skating(&q, n, t, j, &[0], &sp, &mut o), Err(CoreError::Value(a, _)) if a == "pos"));
    }

    #[test]
    fn f32_overflow_falls_back_to_f64() {
        // finite f32 values whose f32 differences overflow: redone in f64
        let (n, t, j) = (1, 4, 1);
        let p: Vec<f32> = [3e38f32, 0.0, 0.0, -3e38, 0.0, 0.0, 3e38, 0.0, 0.0, -3e38, 0.0, 0.0].to_vec();
        let mut o = vec![0.0f32; 1];
        jerk(&p, n, t, j, &mut o).unwrap();
        assert_eq!(o[0], f32::INFINITY); // 2.4e39 does not fit f32, but no NaN error
        let g = vec![0.0f32; 12];
        let a: Vec<f32> = vec![2e19; 12];
        mpjpe(&a, &g, n, t, j, &mut o).unwrap();
        let want = (3.0f64 * 4e38).sqrt() as f32;
        assert!((o[0] - want).abs() <= 1e-6 * want, "{} vs {want}", o[0]);
    }

    #[test]
    fn window_sums_is_the_zero_padded_window_sum() {
        // running sum vs the direct sum of each window, for windows shorter
        // and longer than the line; the two-line version gives the same bits
        for m in [1usize, 2, 3, 7, 20] {
            for w in [1usize, 2, 3, 4, 5, 8, 25] {
                let v: Vec<f64> = noise(m, (m * 31 + w) as u64).iter().map(|x| x.abs() * 3.0).collect();
                let l = w / 2;
                let mut padded = vec![0.0; l];
                padded.extend(&v);
                padded.resize(m + w - 1, 0.0);
                let mut s = vec![0.0; m];
                window_sums(&padded, w, &mut s);
                for f in 0..m {
                    let lo = f as isize - l as isize;
                    let direct: f64 = (lo..lo + w as isize).filter(|&i| i >= 0 && (i as usize) < m).map(|i| v[i as usize]).sum();
                    assert!((s[f] - direct).abs() <= 1e-12 * direct.max(1.0), "m={m} w={w} f={f}: {} vs {direct}", s[f]);
                }
                let other: Vec<f64> = padded.iter().rev().copied().collect();
                let (mut a, mut b, mut c) = (vec![0.0; m], vec![0.0; m], vec![0.0; m]);
                window_sums2(&padded, &other, w, &mut a, &mut b);
                window_sums(&other, w, &mut c);
                assert_eq!(a, s);
                assert_eq!(b, c);
            }
        }
    }

    #[test]
    fn keyframe_lists_from_masks_and_indices() {
        let (n, t) = (3, 19);
        let mask: Vec<u8> = (0..n * t).map(|i| (i % 7 == 0 || i % 11 == 3) as u8).collect();
        let (keys, starts) = keys_from_mask(&mask, n, t);
        assert_eq!(starts.len(), n + 1);
        for i in 0..n {
            let want: Vec<u32> = (0..t).filter(|&f| mask[i * t + f] != 0).map(|f| f as u32).collect();
            assert_eq!(&keys[starts[i]..starts[i + 1]], &want[..]);
        }
        // indices: unsorted with duplicates -> ascending, unique; shared or per sample
        let (k, s) = keys_from_indices(&[5, 1, 5, 0], 2, 4, true, 6).unwrap();
        assert_eq!((k, s), (vec![0, 1, 5, 0, 1, 5], vec![0, 3, 6]));
        let (k, s) = keys_from_indices(&[3, 3, 2, 0], 2, 2, false, 6).unwrap();
        assert_eq!((k, s), (vec![3, 0, 2], vec![0, 1, 3]));
        assert!(matches!(keys_from_indices(&[0, 6], 1, 2, true, 6), Err(CoreError::Value(a, m)) if a == "key_frames" && m.contains("[0, 6]")));
        assert!(keys_from_indices(&[0, 6], 0, 2, true, 6).is_ok()); // no samples: nothing is read
        // every path gives the same numbers (f32 AVX2 and f64), and matches the mask
        let j = 22;
        let p = noise(n * t * j * 3, 4);
        let g: Vec<f64> = noise(n * t * j * 3, 5).iter().zip(&p).map(|(a, b)| a * 0.1 + b).collect();
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        keyframe_error(&p, &g, &mask, n, t, j, &mut a).unwrap();
        keyframe_error_keys(&p, &g, &keys, &starts, n, t, j, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(keyframe_error_keys(&p, &g, &keys, &[0, 0, starts[2], starts[3]], n, t, j, &mut b).is_err());
        // shared indices: range error as keys_from_indices, no keys, no samples
        assert!(matches!(keyframe_error_shared(&p, &g, &[0, 19], n, t, j, &mut b), Err(CoreError::Value(a, m)) if a == "key_frames" && m.contains("[0, 19]")));
        assert!(matches!(keyframe_error_shared(&p, &g, &[], n, t, j, &mut b), Err(CoreError::Value(a, m)) if a == "key_frames" && m.contains("no keyframes")));
        assert!(keyframe_error_shared::<f64>(&[], &[], &[99], 0, t, j, &mut []).is_ok());
    }

    #[test]
    fn keyframe_error_and_mpjpe() {
        let pos = vec![0.0; 2 * 2 * 3];
        let mut gt = pos.clone();
        gt[0] = 3.0;
        gt[1] = 4.0; // joint 0, frame 0: error 5
        let mut out = vec![0.0];
        keyframe_error(&pos, &gt, &[1, 0], 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 2.5);
        keyframe_error(&pos, &gt, &[0, 1], 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 0.0);
        assert!(keyframe_error(&pos, &gt, &[0, 0], 1, 2, 2, &mut out).is_err());
        mpjpe(&pos, &gt, 1, 2, 2, &mut out).unwrap();
        assert_eq!(out[0], 1.25);
    }
}
