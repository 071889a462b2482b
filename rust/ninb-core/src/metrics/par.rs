//! Caller-participating parallel loop for the metric kernels.
//!
//! Why not plain rayon: a metric call is short (0.02-1 ms) and arrives after
//! the pool has slept (the caller does other work between calls). A rayon
//! parallel iterator started from a thread outside the pool makes the
//! caller *block* until a sleeping worker wakes (measured on the 2-core VM:
//! 40-100 us when the other core is idle, 2-4 ms when another process holds
//! it), then waits again to be woken itself; rayon's workers busy-wait only
//! ~30-60 us before they sleep, shorter than the gap between two calls.
//!
//! Here the caller starts on the work at once and a small team of helper
//! threads (the rayon pool size minus one, so `RAYON_NUM_THREADS` sets both)
//! joins, taking chunks from a shared counter; when the caller has run out
//! of chunks it closes the call to late helpers and waits only for those in
//! the middle of a chunk. So a call is never slower than the serial loop by
//! more than the cost of posting it and one chunk. After a job a helper
//! busy-waits (`pause` loops, yielding now and then) for
//! [`DEFAULT_SPINCOUNT`] spins, libgomp's default, or `NINB_SPINCOUNT`, and
//! then sleeps on a condition variable: the calls of a scoring loop find it
//! awake (it starts within a microsecond), a lone call wakes it (a syscall
//! on the caller, and the helper 40-100 us late). Small calls use the team
//! only while it is awake, and a burst of them wakes it ([`use_team`]).
//! One call owns the team at a time; a concurrent call (another Python
//! thread) runs serially.
//!
//! Busy machine: when the other cores are taken (another process), a woken
//! helper is queued behind it or lands on the caller's own core and
//! time-slices with the caller: no gain, only switches. So a helper that
//! finds itself on the caller's core (Linux x86_64: `rdtscp` reports the
//! CPU) takes no chunk and yields (staying runnable, so that the scheduler
//! moves it to an idle core), and when the helpers of a call were late or on
//! the caller's core, the next calls run serially for a while (1, 2, 4 ...
//! 16 calls), then try again. A forked child has no helpers: its calls run
//! serially.
//!
//! Soundness: helpers get the work closure through a lifetime-erased
//! pointer. A helper may only dereference it between a successful *join*
//! (`active += 1`, then `closed` read as false) and its `active -= 1`; the
//! caller, before returning (also when unwinding), sets `closed` and then
//! waits for `active == 0`. Both sides use SeqCst for the join / close
//! handshake (store-then-load on each side), so either the helper sees
//! `closed` and never touches the closure, or the caller sees the helper's
//! increment and waits for it. Panics inside a helper are caught, counted as
//! a failed chunk and re-raised on the caller.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicUsize, Ordering::*};
use std::sync::{Arc, Condvar, Mutex, OnceLock};

/// Work: chunk index -> "all values finite".
type Work<'a> = dyn Fn(usize) -> bool + Sync + 'a;

struct Shared {
    next: AtomicUsize,
    n: usize,
    active: AtomicUsize,
    closed: AtomicBool,
    ok: AtomicBool,
    panicked: AtomicBool,
    /// Lifetime-erased `&Work`; valid while `closed` is false or a helper is active.
    work: *const Work<'static>,
    /// The caller's CPU (`None`: unknown).
    caller_cpu: Option<u32>,
    /// Helpers that took part from another CPU.
    useful: AtomicUsize,
}

// SAFETY: `work` points to a `Sync` closure and is only dereferenced under the
// join/close protocol described in the module documentation.
unsafe impl Send for Shared {}
unsafe impl Sync for Shared {}

impl Shared {
    /// Takes chunks until none are left; returns "all finite".
    fn drain(&self, work: &Work<'_>) -> bool {
        let mut ok = true;
        loop {
            let i = self.next.fetch_add(1, Relaxed);
            if i >= self.n {
                return ok;
            }
            ok &= work(i);
        }
    }
}

/// The CPU this thread runs on, where cheap to know (Linux x86_64 with
/// `rdtscp`, whose TSC_AUX Linux sets to `node << 12 | cpu`).
fn current_cpu() -> Option<u32> {
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    {
        use std::sync::OnceLock;
        static HAS_RDTSCP: OnceLock<bool> = OnceLock::new();
        // SAFETY: cpuid is baseline on x86_64 (a safe function in newer Rust)
        #[allow(unused_unsafe)]
        let has = *HAS_RDTSCP.get_or_init(|| unsafe { (std::arch::x86_64::__cpuid(0x8000_0001).edx >> 27) & 1 == 1 });
        if has {
            let mut aux = 0u32;
            // SAFETY: the CPU supports rdtscp (checked above)
            unsafe { std::arch::x86_64::__rdtscp(&mut aux) };
            return Some(aux & 0xfff);
        }
    }
    None
}

fn helper(sh: Arc<Shared>) {
    // on the caller's core, working would only take turns with the caller:
    // yield (staying runnable, so that the scheduler moves one of the two to
    // an idle core) until this thread runs elsewhere or the call is over
    while sh.caller_cpu.is_some() && current_cpu() == sh.caller_cpu {
        if sh.closed.load(Relaxed) {
            return;
        }
        std::thread::yield_now();
    }
    sh.active.fetch_add(1, SeqCst);
    if sh.closed.load(SeqCst) {
        sh.active.fetch_sub(1, Release);
        return;
    }
    sh.useful.fetch_add(1, Relaxed);
    // SAFETY: joined while open, so the caller waits for `active == 0`
    // before the closure goes away.
    let work: &Work<'_> = unsafe { &*sh.work };
    match catch_unwind(AssertUnwindSafe(|| sh.drain(work))) {
        Ok(true) => {}
        Ok(false) => sh.ok.store(false, Relaxed),
        Err(_) => {
            sh.panicked.store(true, Relaxed);
            // no more chunks for anyone: the caller re-raises
            sh.next.store(usize::MAX / 2, Relaxed);
        }
    }
    sh.active.fetch_sub(1, Release);
}

/// The helper threads of the metric loops: `size` threads that wait for a
/// job (a [`Shared`] posted by [`run_chunks`]), first busy (`spins` spins
/// after their last job, so that the calls of a scoring loop find them
/// awake), then asleep on a condition variable.
struct Team {
    state: Mutex<Post>,
    wake: Condvar,
    /// `Post::epoch`, for the busy-waiting helpers (read without the lock).
    epoch: AtomicU64,
    /// Helpers asleep on `wake` (a call wakes them, at a syscall's cost).
    sleeping: AtomicUsize,
    /// A call owns the team (concurrent calls run serially instead).
    busy: AtomicBool,
    /// Helper threads that started.
    size: AtomicUsize,
    /// Busy-wait spins before a helper sleeps.
    spins: u64,
    /// The CPU of the latest call's caller ([`NO_CPU`]: unknown).
    caller_cpu: AtomicU32,
    /// Calls posted to the team, and those a helper took part in.
    posted: AtomicU64,
    helped: AtomicU64,
    /// Nanoseconds from `born` to the latest call that could use the team.
    last_call: AtomicU64,
    born: std::time::Instant,
    /// The process that started the helpers.
    pid: u32,
    /// [`FORKED`] is kept up to date (the fork handler is installed).
    atfork: bool,
}

/// Set in a forked child (by the `pthread_atfork` handler).
static FORKED: AtomicBool = AtomicBool::new(false);

#[cfg(unix)]
extern "C" fn mark_forked() {
    FORKED.store(true, Relaxed);
}

/// Installs the fork handler; `false` where there is none.
fn watch_forks() -> bool {
    #[cfg(unix)]
    {
        // SAFETY: registers a handler that only stores to an atomic (async-signal-safe)
        unsafe { libc::pthread_atfork(None, None, Some(mark_forked)) == 0 }
    }
    #[cfg(not(unix))]
    {
        false
    }
}

const NO_CPU: u32 = u32::MAX;

/// Metric calls posted to the helper team, and how many of them a helper
/// took part in (process-wide counters, for benchmarks).
pub fn team_stats() -> (u64, u64) {
    let t = Team::get();
    (t.posted.load(Relaxed), t.helped.load(Relaxed))
}

/// The job posted to the team: `epoch` counts posts, `job` is the current
/// one (`None` between calls).
struct Post {
    epoch: u64,
    job: Option<Arc<Shared>>,
}

/// Busy-wait spins (`pause` loops) of an idle helper when `NINB_SPINCOUNT`
/// is unset: libgomp's default `GOMP_SPINCOUNT` (about 7.5 ms on the 2-core
/// VM; the Intel OpenMP runtime waits 200 ms).
pub const DEFAULT_SPINCOUNT: u64 = 300_000;

/// `NINB_SPINCOUNT` (a whole number; unset or unparsable: the default, and
/// the Python package rejects an unparsable value when it is imported).
fn spincount_from_env() -> u64 {
    std::env::var("NINB_SPINCOUNT").ok().and_then(|v| v.trim().parse::<u64>().ok()).unwrap_or(DEFAULT_SPINCOUNT)
}

impl Team {
    /// The process-wide team, `rayon::current_num_threads() - 1` helpers
    /// (started on first use; a thread that fails to start is left out).
    fn get() -> &'static Team {
        static TEAM: OnceLock<&'static Team> = OnceLock::new();
        TEAM.get_or_init(|| {
            let want = rayon::current_num_threads().saturating_sub(1);
            let team: &'static Team = Box::leak(Box::new(Team {
                state: Mutex::new(Post { epoch: 0, job: None }),
                wake: Condvar::new(),
                epoch: AtomicU64::new(0),
                sleeping: AtomicUsize::new(0),
                busy: AtomicBool::new(false),
                size: AtomicUsize::new(0),
                spins: spincount_from_env(),
                caller_cpu: AtomicU32::new(NO_CPU),
                posted: AtomicU64::new(0),
                helped: AtomicU64::new(0),
                last_call: AtomicU64::new(0),
                born: std::time::Instant::now(),
                pid: std::process::id(),
                atfork: watch_forks(),
            }));
            let started = (0..want)
                .filter(|k| std::thread::Builder::new().name(format!("ninb-metrics-{k}")).spawn(move || team.serve()).is_ok())
                .count();
            team.size.store(started, Release);
            team
        })
    }

    /// A helper's life: wait for the next post, help with it, repeat.
    fn serve(&'static self) {
        let mut seen = 0u64;
        loop {
            let job = self.next_job(&mut seen);
            if let Some(sh) = job {
                helper(sh);
            }
        }
    }

    /// Waits for a post newer than `seen` (busy for `spins` spins, then
    /// asleep) and returns its job (`None`: the call already finished).
    fn next_job(&self, seen: &mut u64) -> Option<Arc<Shared>> {
        // on the last caller's core, busy-waiting would take turns with it:
        // yield instead (staying runnable, so that the scheduler moves one of
        // the two to an idle core; asleep, this thread would be woken there
        // again)
        let on_callers_core = || {
            let c = self.caller_cpu.load(Relaxed);
            c != NO_CPU && current_cpu() == Some(c)
        };
        let mut k = 0u64;
        let mut yielding = on_callers_core();
        while k < self.spins && self.epoch.load(Acquire) == *seen {
            k += 1;
            if yielding {
                std::thread::yield_now();
                // a yield is ~100 spins' time or more
                k += 99;
                yielding = on_callers_core();
                continue;
            }
            std::hint::spin_loop();
            if k % 8192 == 0 {
                yielding = on_callers_core();
                // let a thread queued on this core run
                std::thread::yield_now();
            }
        }
        let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if st.epoch == *seen {
            self.sleeping.fetch_add(1, SeqCst);
            while st.epoch == *seen {
                st = self.wake.wait(st).unwrap_or_else(|e| e.into_inner());
            }
            self.sleeping.fetch_sub(1, SeqCst);
        }
        *seen = st.epoch;
        st.job.clone()
    }

    /// Posts `sh` (waking sleeping helpers); `false` when another call owns the team.
    fn post(&self, sh: &Arc<Shared>) -> bool {
        if !self.usable() || self.busy.compare_exchange(false, true, Acquire, Relaxed).is_err() {
            return false;
        }
        self.caller_cpu.store(sh.caller_cpu.unwrap_or(NO_CPU), Relaxed);
        let sleepers = {
            let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
            st.epoch += 1;
            st.job = Some(Arc::clone(sh));
            self.epoch.store(st.epoch, Release);
            self.sleeping.load(SeqCst)
        };
        if sleepers > 0 {
            self.wake.notify_all();
        }
        true
    }

    /// Wakes sleeping helpers without a job (they busy-wait again), unless
    /// a call owns the team.
    fn nudge(&self) {
        if !self.usable() || self.sleeping.load(Relaxed) == 0 || self.busy.compare_exchange(false, true, Acquire, Relaxed).is_err() {
            return;
        }
        {
            let mut st = self.state.lock().unwrap_or_else(|e| e.into_inner());
            st.epoch += 1;
            st.job = None;
            self.epoch.store(st.epoch, Release);
        }
        self.wake.notify_all();
        self.busy.store(false, Release);
    }

    /// Takes the finished call's job back and frees the team.
    fn retire(&self) {
        self.state.lock().unwrap_or_else(|e| e.into_inner()).job = None;
        self.busy.store(false, Release);
    }

    /// Whether every helper is busy-waiting (none asleep) right now.
    fn awake(&self) -> bool {
        self.sleeping.load(Relaxed) == 0
    }

    /// Helpers exist, and this is the process that started them: a forked
    /// child has none (and its copy of the team's lock may be held by a
    /// helper of the parent forever), so its calls run serially. Known from
    /// a `pthread_atfork` handler (a flag, no syscall per call), else from
    /// the process id.
    fn usable(&self) -> bool {
        self.size.load(Acquire) > 0
            && if self.atfork { !FORKED.load(Relaxed) } else { std::process::id() == self.pid }
    }
}

/// Frees the team when the call ends (also on unwind, after [`Close`]).
struct Retire(&'static Team);

impl Drop for Retire {
    fn drop(&mut self) {
        self.0.retire();
    }
}

/// Closes the loop to new helpers and waits for the joined ones (also on unwind).
struct Close<'a>(&'a Shared);

impl Drop for Close<'_> {
    fn drop(&mut self) {
        self.0.closed.store(true, SeqCst);
        let mut spins = 0u32;
        while self.0.active.load(SeqCst) != 0 {
            // a joined helper finishes its current chunk (microseconds)
            if spins < 1 << 12 {
                std::hint::spin_loop();
                spins += 1;
            } else {
                std::thread::yield_now();
            }
        }
    }
}

/// Runs `work(i)` for every chunk `i < n` on this thread and the team's
/// helpers; returns whether every call returned true. `!parallel` (or
/// `n < 2`, or another call owning the team) runs serially. Panics in any
/// chunk are re-raised here (after every helper has left).
pub(crate) fn run_chunks<F: Fn(usize) -> bool + Sync>(n: usize, parallel: bool, work: F) -> bool {
    if !parallel || n < 2 || Backoff::skip() {
        return (0..n).fold(true, |ok, i| work(i) & ok);
    }
    let wref: &Work<'_> = &work;
    // SAFETY: only erases the lifetime; see the protocol above.
    let wptr: *const Work<'static> = unsafe { std::mem::transmute::<*const Work<'_>, *const Work<'static>>(wref) };
    let sh = Arc::new(Shared {
        next: AtomicUsize::new(0),
        n,
        active: AtomicUsize::new(0),
        closed: AtomicBool::new(false),
        ok: AtomicBool::new(true),
        panicked: AtomicBool::new(false),
        work: wptr,
        caller_cpu: current_cpu(),
        useful: AtomicUsize::new(0),
    });
    let team = Team::get();
    if !team.post(&sh) {
        return (0..n).fold(true, |ok, i| work(i) & ok);
    }
    let ok = {
        // drop order: `_close` (no helper inside `work` any more), then `_retire`
        let _retire = Retire(team);
        let _close = Close(&sh);
        sh.drain(&work)
    };
    let helped = sh.useful.load(Relaxed) > 0;
    team.posted.fetch_add(1, Relaxed);
    team.helped.fetch_add(helped as u64, Relaxed);
    Backoff::record(helped);
    if sh.panicked.load(Relaxed) {
        panic!("a metric kernel panicked in a helper thread");
    }
    ok && sh.ok.load(Relaxed)
}

/// Serial runs after calls whose helpers did not help (process-wide; a
/// heuristic, so the races between concurrent callers do not matter).
struct Backoff;

static SKIP: AtomicU32 = AtomicU32::new(0);
static PENALTY: AtomicU32 = AtomicU32::new(0);
const MAX_PENALTY: u32 = 16;

impl Backoff {
    /// Whether this call should run serially (and counts it).
    fn skip() -> bool {
        let s = SKIP.load(Relaxed);
        if s == 0 {
            return false;
        }
        SKIP.store(s - 1, Relaxed);
        true
    }

    fn record(helped: bool) {
        if helped {
            PENALTY.store(0, Relaxed);
        } else {
            let p = (PENALTY.load(Relaxed) * 2).clamp(1, MAX_PENALTY);
            PENALTY.store(p, Relaxed);
            SKIP.store(p, Relaxed);
        }
    }
}

/// Whether a call reading about `values` values (weighted by the kernel's
/// cost per value) shares its work with the team: calls of at least
/// `min_values`, and calls of at least [`AWAKE_MIN_VALUES`] while every
/// helper is awake; else it runs serially (waking a sleeping helper costs
/// the caller up to ~30 us and the helper starts 40-100 us later on the
/// 2-core VM). The team has the rayon pool size minus one helpers, so that
/// the caller and its helpers use as many threads as the pool has.
///
/// A small call that finds the helpers asleep runs serially; when it comes
/// less than [`BURST_GAP_NS`] after the previous call (a scoring loop after
/// a pause), it also wakes them for the calls that follow, so that a stream
/// of small calls does not stay serial for good.
pub(crate) fn use_team(values: usize, min_values: usize) -> bool {
    if values < AWAKE_MIN_VALUES {
        return false;
    }
    let team = Team::get();
    if !team.usable() {
        return false;
    }
    let now = team.born.elapsed().as_nanos() as u64;
    let gap = now.saturating_sub(team.last_call.swap(now, Relaxed));
    if values >= min_values || team.awake() {
        return true;
    }
    // (helpers that do not busy-wait would only fall asleep again)
    if gap < BURST_GAP_NS && team.spins > 0 {
        team.nudge();
    }
    false
}

/// Smallest call that busy-waiting helpers share (~1.5-3 us of work: a post
/// and the join cost ~1 us).
pub(crate) const AWAKE_MIN_VALUES: usize = 1 << 14;

/// Two calls closer than this (start to start) are a burst: a small call
/// then wakes sleeping helpers (a wake-up costs the caller a syscall, a
/// few microseconds, so it is not paid for calls that come one by one).
const BURST_GAP_NS: u64 = 1_000_000;

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn every_chunk_runs_once() {
        for n in [0usize, 1, 2, 3, 17, 1000] {
            for h in [false, true] {
                let hits: Vec<AtomicU64> = (0..n).map(|_| AtomicU64::new(0)).collect();
                let ok = run_chunks(n, h, |i| {
                    hits[i].fetch_add(1, Relaxed);
                    i != 5
                });
                assert!(hits.iter().all(|x| x.load(Relaxed) == 1), "n={n} h={h}");
                assert_eq!(ok, n <= 5, "n={n} h={h}");
            }
        }
    }

    #[test]
    fn concurrent_callers_each_run_every_chunk_once() {
        // one call owns the team, the others run serially: all must be exact
        std::thread::scope(|sc| {
            for t in 0..4u64 {
                sc.spawn(move || {
                    for round in 0..200u64 {
                        let n = 2 + ((t * 7 + round) % 40) as usize;
                        let hits: Vec<AtomicU64> = (0..n).map(|_| AtomicU64::new(0)).collect();
                        assert!(run_chunks(n, true, |i| {
                            hits[i].fetch_add(1, Relaxed);
                            true
                        }));
                        assert!(hits.iter().all(|x| x.load(Relaxed) == 1), "thread {t} round {round}");
                    }
                });
            }
        });
    }

    #[test]
    fn helpers_join_awake_and_after_sleeping() {
        let team = Team::get();
        if team.size.load(Relaxed) == 0 {
            return; // one-thread pool: nothing to join
        }
        let on_helper = |rounds: usize| {
            (0..rounds).any(|_| {
                let seen = AtomicBool::new(false);
                run_chunks(32, true, |_| {
                    // busy, as a kernel is (a sleeping caller frees its core for the helper)
                    let t0 = std::time::Instant::now();
                    while t0.elapsed() < std::time::Duration::from_micros(200) {
                        std::hint::spin_loop();
                    }
                    if std::thread::current().name().is_some_and(|n| n.starts_with("ninb-metrics-")) {
                        seen.store(true, Relaxed);
                    }
                    true
                });
                seen.load(Relaxed)
            })
        };
        // a 6 ms call leaves time for even a sleeping helper to wake and join
        // retries: other tests may hold the team or the other core for a while
        assert!(on_helper(200), "no chunk ran on a helper thread");
        std::thread::sleep(std::time::Duration::from_millis(50)); // past the busy-wait: asleep
        assert!(on_helper(200), "no chunk ran on a helper after it slept");
    }

    #[test]
    fn a_burst_of_small_calls_wakes_sleeping_helpers() {
        let team = Team::get();
        if team.size.load(Relaxed) == 0 || team.spins > 10_000_000 {
            return; // one-thread pool, or helpers that (almost) never sleep
        }
        // past the busy-wait window: asleep, so small calls run serially...
        std::thread::sleep(std::time::Duration::from_millis(50));
        // ...until a burst of them has woken the helpers (retries: other tests
        // may post calls that keep them busy or awake meanwhile)
        let woke = (0..2000).any(|_| {
            std::thread::sleep(std::time::Duration::from_micros(100));
            use_team(AWAKE_MIN_VALUES, usize::MAX)
        });
        assert!(woke, "small calls never found the helpers awake again");
    }

    #[test]
    fn helper_panic_is_reraised() {
        let r = std::panic::catch_unwind(|| {
            run_chunks(64, true, |i| {
                if i == 40 {
                    panic!("boom");
                }
                std::thread::sleep(std::time::Duration::from_micros(50));
                true
            })
        });
        assert!(r.is_err());
    }
}
