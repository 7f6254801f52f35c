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
//! first parallel op. Tests do not call it (they run inside a threaded harness, where setting
//! the environment is unsound); their numbers do not depend on it.

/// The environment variable candle sizes its element-wise pool by.
pub const CANDLE_THREADS_VAR: &str = "CANDLE_NUM_THREADS";

/// Gives candle's element-wise pool one thread unless [`CANDLE_THREADS_VAR`] is already set
/// (see the module docs), and returns the value candle will read. It writes the environment:
/// call it before any other thread of the process starts.
#[allow(unsafe_code)]
pub fn configure() -> String {
    if let Some(set) = std::env::var_os(CANDLE_THREADS_VAR) {
        let set = set.to_string_lossy().into_owned();
        tracing::debug!(threads = %set, "{CANDLE_THREADS_VAR} kept as set");
        return set;
    }
    // SAFETY: called first thing in `main`, before the process starts another thread, so no
    // other thread reads or writes the environment concurrently (the documented contract).
    unsafe { std::env::set_var(CANDLE_THREADS_VAR, "1") };
    tracing::debug!("candle's element-wise pool set to one thread");
    "1".into()
}

/// Runs `f` on a worker of rayon's global pool and returns its result (the calling thread
/// waits); called on a worker already, it just runs `f`.
///
/// A parallel op started outside the pool is handed to the pool's queue and its caller blocks
/// until the workers finish, so every kernel of a pass paid a queue hand-off, a wake-up and a
/// latch. Started on a worker, the op's first part runs in place and the other worker steals
/// the rest. The editor's engine thread and the CLI run their work through this. Measured with
/// the model benchmark's edit profile (`--only edit`, three alternating pairs, 2 cores): edit
/// step 38.6 / 39.7 / 43.8 ms from the calling thread, 32.2 / 33.2 / 37.7 ms on the pool.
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
