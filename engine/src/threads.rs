//! The process's CPU threads for the neural passes: rayon's pool runs the engine's kernels
//! (convolutions, group norm, resampling) and candle's matmuls; candle 0.11 keeps a second
//! pool of its own (`candle-bp-*` threads) for its element-wise ops and reductions, whose
//! workers spin for about a millisecond after every op before they park.
//!
//! On a machine with few cores the two pools fight: after each of candle's small ops (the
//! sums, products and copies between two convolutions) its spinning worker holds a core, so
//! the rayon worker that the next convolution wakes gets no CPU until the spin ends, and the
//! convolution runs on one thread. Measured on the 2-core machine (model benchmark, same run):
//! a stride-1 16 -> 16 channel input gradient at 16^3 took 1.05 ms inside a backward against
//! 0.55 ms as a plain forward of the same size, and only one rayon worker ran its tiles; with
//! candle's pool at one thread the edit step went from 57.3 to 41.8 ms, the training step at
//! batch 8 from 1673 to 1284 ms and a decode from 394 to 250 ms.
//!
//! [`configure`] therefore gives candle's pool one thread (the caller's: its element-wise ops
//! run inline, as they did before candle had the pool) unless `CANDLE_NUM_THREADS` is set, and
//! leaves rayon's pool (`RAYON_NUM_THREADS`, default one thread per core) to the kernels and
//! the matmuls (`CANDLE_NUM_THREADS=2` brings candle's pool back, for a side-by-side run).
//! [`on_pool`] runs a whole pass on one of rayon's workers, so its kernels start in place.
//! Call [`configure`] once, first thing in `main` (the CLI, the editor, the benchmarks),
//! before any other thread starts: candle reads the variable when its pool starts, at its
//! first parallel op, and it checks that the process has no other thread before it writes the
//! environment (it leaves it alone otherwise, e.g. inside the threaded test harness, whose
//! numbers do not depend on it).

/// The environment variable candle sizes its element-wise pool by.
pub const CANDLE_THREADS_VAR: &str = "CANDLE_NUM_THREADS";

/// Stack of each rayon worker: the main thread's usual 8 MiB, since [`on_pool`] moves the CLI's
/// whole command (candle's backward walks its graph recursively) off the main thread.
pub const WORKER_STACK_BYTES: usize = 8 << 20;

/// Gives candle's element-wise pool one thread unless [`CANDLE_THREADS_VAR`] is already set,
/// and starts rayon's global pool with [`WORKER_STACK_BYTES`] stacks (threads as
/// `RAYON_NUM_THREADS` says, default one per core); see the module docs. Returns the value
/// candle will read, or `None` when it left the environment alone: where the process already
/// runs other threads (writing the environment would then be unsound) or is not on Linux,
/// where that cannot be checked.
pub fn configure() -> Option<String> {
    let candle = configure_candle();
    if let Err(e) = rayon::ThreadPoolBuilder::new()
        .stack_size(WORKER_STACK_BYTES)
        .build_global()
    {
        tracing::debug!("rayon's pool was already started: {e}");
    }
    candle
}

#[allow(unsafe_code)]
fn configure_candle() -> Option<String> {
    if let Some(set) = std::env::var_os(CANDLE_THREADS_VAR) {
        let set = set.to_string_lossy().into_owned();
        tracing::debug!(threads = %set, "{CANDLE_THREADS_VAR} kept as set");
        return Some(set);
    }
    if !single_threaded() {
        tracing::warn!(
            "{CANDLE_THREADS_VAR} not set: the process already runs other threads (call \
             threads::configure first in main)"
        );
        return None;
    }
    // SAFETY: the process has one thread, this one, so nothing reads or writes the
    // environment concurrently.
    unsafe { std::env::set_var(CANDLE_THREADS_VAR, "1") };
    tracing::debug!("candle's element-wise pool set to one thread");
    Some("1".into())
}

/// Whether this process runs exactly one thread (Linux: `Threads:` of `/proc/self/status`);
/// `false` where that cannot be read.
fn single_threaded() -> bool {
    std::fs::read_to_string("/proc/self/status").is_ok_and(|status| {
        status
            .lines()
            .find_map(|l| l.strip_prefix("Threads:"))
            .is_some_and(|n| n.trim() == "1")
    })
}

/// Runs `f` on a worker of rayon's global pool and returns its result (the calling thread
/// waits); called on a worker already, it just runs `f`.
///
/// A parallel op started outside the pool is handed to the pool's queue and its caller blocks
/// until the workers finish, so every kernel of a pass paid a queue hand-off, a wake-up and a
/// latch. Started on a worker, the op's first part runs in place and the other worker steals
/// the rest. The editor's engine thread and the CLI run their work through this. `f` must not
/// wait for other rayon work from outside its own parallel calls (a channel fed by a job of
/// the pool, say): it holds a worker while it waits, and with one worker nothing would run.
/// Measured with the model benchmark's edit profile (`--only edit`, three alternating pairs,
/// 2 cores): edit step 38.6 / 39.7 / 43.8 ms from the calling thread, 32.2 / 33.2 / 37.7 ms on
/// the pool.
pub fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        return f();
    }
    rayon::scope(|_| f())
}

#[cfg(test)]
mod tests {
    use super::on_pool;

    #[test]
    fn the_environment_is_left_alone_once_other_threads_run() {
        // The harness runs tests on threads of its own: writing the environment is refused.
        assert!(!super::single_threaded());
        if std::env::var_os(super::CANDLE_THREADS_VAR).is_none() {
            assert_eq!(super::configure_candle(), None);
            assert!(std::env::var_os(super::CANDLE_THREADS_VAR).is_none());
        }
    }

    #[test]
    fn on_pool_runs_on_a_rayon_worker_and_nests_in_place() {
        assert_eq!(
            rayon::current_thread_index(),
            None,
            "tests start off the pool"
        );
        let (outer, inner) = on_pool(|| {
            let outer = rayon::current_thread_index();
            (outer, on_pool(rayon::current_thread_index))
        });
        assert!(outer.is_some(), "the closure ran on a worker");
        assert_eq!(inner, outer, "a nested call runs where it is");
        let panicked = std::panic::catch_unwind(|| on_pool(|| panic!("engine failure")));
        assert!(panicked.is_err(), "a panic reaches the caller");
    }
}
