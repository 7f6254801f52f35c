//! The process's heap, tuned for the neural passes: every candle op allocates its output, and a
//! training step or a 128^3 load allocates and frees hundreds of tensors of 1-20 MiB. glibc
//! serves blocks that large with a fresh `mmap` and returns them with `munmap` on free, so
//! every tensor paid its page faults again (a tenth of a training step's samples sat in the
//! kernel's fault handler, and `munmap`'s TLB shootdowns interrupt the other thread). [`tune`]
//! raises the `mmap` threshold to glibc's maximum (32 MiB) and keeps up to 1 GiB of freed memory
//! at the top of the heap, so freed tensors are reused in place, already mapped. It also keeps
//! every thread on the main heap (`M_ARENA_MAX` 1): a rayon worker otherwise allocates from an
//! arena of its own, whose heaps glibc shrinks (and so unmaps) as tensors are freed, and the
//! editor's load runs on a worker (`threads::on_pool`). Measured with `perf stat` on the model
//! benchmark's edit profile (`--only edit`, five interleaved pairs, session 30): 393k-594k page
//! faults and a load at 128^3 of 2.69-3.51 s with the arenas, 92k faults and 2.23-2.75 s on
//! the main heap (in the slow runs the group norms took 2.5x as long: the faults, not the
//! kernels).
//!
//! Call it once, first thing in `main` (the CLI, the editor, the benchmarks); elsewhere
//! (another libc, tests) it changes nothing. `CNS_MALLOC=default` leaves glibc's defaults, for
//! side-by-side runs.
//!
//! 32 MiB is as high as glibc lets the threshold go, and training makes tensors that large: the
//! detail decoder's activations at batch 16 are 32^3 cells x 16 channels x 16 shapes x 4 bytes =
//! 32 MiB, which with malloc's header is just over the threshold, so a detail-decoder run spent
//! 30% of its samples in the kernel (page faults, zeroing, TLB shootdowns).
//! [`tune_for_training`] turns `mmap` off for a training process (the `train` command calls it;
//! so do the tests that run that command in their own process): a grown decoder's step at batch
//! 16 on one thread went from 6.6 / 5.9 / 6.5 s to 4.3 / 4.3 / 4.6 s in three interleaved pairs
//! (the same losses), its peak resident memory from 1.4 to 2.2 GiB (freed blocks stay in the
//! heap). A thread that got an arena of its own before [`tune`] (an arena's heaps hold up to
//! 64 MiB) still maps a block larger than that, whatever the setting; threads started after it
//! share the main heap, which has no such limit. The editor keeps `mmap` for large blocks: it
//! lives long and its tensors are smaller.

/// Tunes glibc's `malloc` for large, short-lived tensors (see the module docs). Returns whether
/// the settings took; a no-op that returns `false` where the C library is not glibc.
pub fn tune() -> bool {
    if std::env::var_os("CNS_MALLOC").is_some_and(|v| v == "default") {
        tracing::debug!("CNS_MALLOC=default: glibc's malloc settings kept");
        return false;
    }
    imp::tune()
}

/// [`tune`], and then no `mmap` at all for a training process (see the module docs): every
/// block comes from the heap and is reused there. Returns whether the settings took.
pub fn tune_for_training() -> bool {
    tune() && imp::no_mmap()
}

/// Hands the heap's free memory back to the system (`malloc_trim`), e.g. after a training run
/// in a process that goes on with smaller work. Returns whether any was released.
pub fn release() -> bool {
    imp::release()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod imp {
    /// glibc's largest accepted `M_MMAP_THRESHOLD` on 64-bit targets (`HEAP_MAX_SIZE / 2`).
    const MMAP_THRESHOLD: libc::c_int = 32 << 20;
    /// Freed memory kept at the top of the heap before glibc trims it.
    const TRIM_THRESHOLD: libc::c_int = 1 << 30;

    #[allow(unsafe_code)]
    pub fn tune() -> bool {
        // SAFETY: mallopt only sets allocator parameters; glibc takes its arena locks for it,
        // so it is sound to call while other threads allocate.
        let mmap = unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) };
        // SAFETY: as above.
        let trim = unsafe { libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) };
        // SAFETY: as above; threads that already have an arena keep it, so this is called
        // first thing in `main`.
        let arenas = unsafe { libc::mallopt(libc::M_ARENA_MAX, 1) };
        let ok = mmap == 1 && trim == 1 && arenas == 1;
        tracing::debug!(mmap, trim, arenas, "malloc tuned for tensors");
        ok
    }

    #[allow(unsafe_code)]
    pub fn no_mmap() -> bool {
        // SAFETY: as in `tune`; with no mmap, glibc serves large blocks from its heaps.
        let ok = unsafe { libc::mallopt(libc::M_MMAP_MAX, 0) } == 1;
        tracing::debug!(ok, "malloc: no mmap for training");
        ok
    }

    #[allow(unsafe_code)]
    pub fn release() -> bool {
        // SAFETY: malloc_trim only returns free pages of glibc's heaps to the system.
        unsafe { libc::malloc_trim(0) == 1 }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    pub fn tune() -> bool {
        false
    }

    pub fn no_mmap() -> bool {
        false
    }

    pub fn release() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    /// The allocator's settings are the process's: the two tests that change them take turns
    /// (else one's `tune` can turn mmap back on between the other's tuning and its check).
    static SETTINGS: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn glibc_accepts_the_settings() {
        let _turn = SETTINGS.lock().unwrap_or_else(|e| e.into_inner());
        let took = super::tune();
        let default = std::env::var_os("CNS_MALLOC").is_some_and(|v| v == "default");
        assert_eq!(
            took,
            !default && cfg!(all(target_os = "linux", target_env = "gnu"))
        );
        // Large blocks still allocate, fill and free as before.
        let v = vec![1.0f32; 8 << 20];
        assert_eq!(v.iter().sum::<f32>(), (8 << 20) as f32);
    }

    #[test]
    fn a_training_process_allocates_past_the_mmap_threshold_from_the_heap() {
        let _turn = SETTINGS.lock().unwrap_or_else(|e| e.into_inner());
        let took = super::tune_for_training();
        let default = std::env::var_os("CNS_MALLOC").is_some_and(|v| v == "default");
        assert_eq!(
            took,
            !default && cfg!(all(target_os = "linux", target_env = "gnu"))
        );
        // Blocks over the 32 MiB threshold, from this thread and from another (on the main
        // heap since `tune`, or in an arena of its own where the harness made one first).
        for len in [10usize << 20, 40 << 20] {
            let v = vec![2u8; len];
            assert_eq!(v.iter().map(|&b| b as usize).sum::<usize>(), 2 * len);
            let h = std::thread::spawn(move || vec![3u8; len].iter().filter(|&&b| b == 3).count());
            assert_eq!(h.join().expect("thread"), len);
        }
        // And none of them is a mapping of its own.
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        if took {
            #[allow(unsafe_code)]
            // SAFETY: mallinfo2 only reads the allocator's statistics.
            let mapped = || unsafe { libc::mallinfo2() }.hblks;
            let before = mapped();
            let v = vec![4u8; 40 << 20];
            assert_eq!(mapped(), before, "a 40 MiB block was mmapped");
            drop(v);
        }
    }
}
