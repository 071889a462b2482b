//! Caller-participating parallel loop for the metric kernels.
//!
//! Why not plain rayon: a metric call is short (0.05-1 ms) and arrives after
//! the pool has slept for milliseconds (the caller does other work between
//! calls). A rayon parallel iterator started from a thread outside the pool
//! makes the caller *block* until a sleeping worker wakes (measured on the
//! 2-core VM: 40-100 us when the other core is idle, 2-4 ms when another
//! process holds it), then waits again to be woken itself. Here the caller
//! starts on the work at once and helpers (rayon jobs) join when they get to
//! run, taking chunks from a shared counter; when the caller has run out of
//! chunks it cancels helpers that have not started yet and waits only for
//! those in the middle of a chunk. So a call is never slower than the serial
//! loop by more than the cost of queueing the helper jobs and one chunk.
//!
//! Busy machine: when the other cores are taken (another process), a woken
//! helper is queued behind it or lands on the caller's own core and
//! time-slices with the caller: no gain, only switches. So a helper that
//! finds itself on the caller's core (Linux x86_64: `rdtscp` reports the
//! CPU) takes no chunk, and when the helpers of a call were late or on the
//! caller's core, the next calls run serially for a while (1, 2, 4 ... 16
//! calls), then try again.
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
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering::*};
use std::sync::Arc;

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
    sh.active.fetch_add(1, SeqCst);
    if sh.closed.load(SeqCst) {
        sh.active.fetch_sub(1, Release);
        return;
    }
    if sh.caller_cpu.is_some() && current_cpu() == sh.caller_cpu {
        // on the caller's core: running here only takes turns with the caller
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

/// Runs `work(i)` for every chunk `i < n` on this thread plus up to
/// `helpers` rayon jobs; returns whether every call returned true.
/// `helpers == 0` (or `n < 2`) runs serially. Panics in any chunk are
/// re-raised here (after every helper has left).
pub(crate) fn run_chunks<F: Fn(usize) -> bool + Sync>(n: usize, helpers: usize, work: F) -> bool {
    if helpers == 0 || n < 2 || Backoff::skip() {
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
    let ok = {
        let _close = Close(&sh);
        for _ in 0..helpers.min(n - 1) {
            let s = Arc::clone(&sh);
            rayon::spawn(move || helper(s));
        }
        sh.drain(&work)
    }; // `_close` dropped here: no helper is inside `work` any more
    Backoff::record(sh.useful.load(Relaxed) > 0);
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

/// Helper count for a call reading about `values` values (weighted by the
/// kernel's cost per value): 0 (serial) below `min_values`, where waking a
/// helper costs more than it saves (a woken helper starts 40-100 us later
/// on the 2-core VM), else the rayon pool size minus one, so that the caller
/// and its helpers together use as many threads as the pool has.
pub(crate) fn helpers_for(values: usize, min_values: usize) -> usize {
    if values < min_values {
        return 0;
    }
    rayon::current_num_threads().saturating_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    #[test]
    fn every_chunk_runs_once() {
        for n in [0usize, 1, 2, 3, 17, 1000] {
            for h in [0usize, 1, 3] {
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
    fn helper_panic_is_reraised() {
        let r = std::panic::catch_unwind(|| {
            run_chunks(64, 1, |i| {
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
