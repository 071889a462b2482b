//! When the kernels hand work to rayon's pool.
//!
//! Two rules, in one place so that every parallel loop of the crate obeys
//! them:
//! - small calls stay on the calling thread: waking the pool costs tens of
//!   microseconds, more than a call of a few thousand values takes;
//! - a forked child never uses the pool. `fork` copies rayon's global pool
//!   object but not its worker threads, so a job posted there would wait
//!   forever (torch `DataLoader` workers and `multiprocessing` fork). The
//!   process that first asks is remembered; any other process runs serially.
//!
//! Parallel loops take [`min_len`] as their `with_min_len`: a loop that may
//! not split never posts a job, it runs where it is called.

use std::sync::OnceLock;

/// Calls reading fewer values than this run on the calling thread: about
/// 1 ms of work. On an idle machine the pool starts in tens of microseconds;
/// when other processes keep the cores busy, the calling thread can wait a
/// scheduler time slice (milliseconds) for a worker that holds part of the
/// batch, which only a call of this size or more can absorb (BENCHMARKS.md).
pub const PAR_MIN_VALUES: usize = 1 << 20;

static POOL_OWNER: OnceLock<u32> = OnceLock::new();

/// Records this process as the one that may use the pool; call it before
/// anything can fork (the Python module does so when it is imported).
pub fn init() {
    POOL_OWNER.get_or_init(std::process::id);
}

/// Whether a call reading `values` values may use the pool.
pub fn parallel(values: usize) -> bool {
    let owner = *POOL_OWNER.get_or_init(std::process::id);
    values >= PAR_MIN_VALUES && owner == std::process::id()
}

/// `with_min_len` for a loop over `items` items that reads `values` values:
/// `per_job` items per job when the call may use the pool, else all of them
/// (one job: the loop runs on the calling thread).
pub fn min_len(values: usize, per_job: usize) -> usize {
    if parallel(values) {
        per_job.max(1)
    } else {
        usize::MAX
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_calls_stay_serial() {
        assert_eq!(min_len(PAR_MIN_VALUES - 1, 4), usize::MAX);
        assert_eq!(min_len(PAR_MIN_VALUES, 4), 4);
        assert_eq!(min_len(PAR_MIN_VALUES, 0), 1);
    }
}
