//! Element-wise loops compiled for the CPU's widest vector instructions.
//!
//! The engine builds for baseline x86-64 (SSE2: 4 lanes, no FMA), so its plain loops (the group
//! norm's statistics, its SiLU and their backward) ran at 4 lanes, or scalar where the
//! reductions did not vectorise, while the convolutions' hand-written kernels used AVX-512: the
//! fused group norm + SiLU took ten times the PyTorch twin's time on the same data. [`run_at`]
//! calls a closure through a copy of itself compiled with `#[target_feature]` for AVX-512 (or
//! AVX2 + FMA), so the loops inside it, written once in plain Rust and marked
//! `#[inline(always)]`, vectorise to the full width. Callers pass [`level`], detected once per
//! process (tests pass each of [`Level::available`] in turn); `CNS_SIMD` (`avx2`, `base`) caps
//! it, for side-by-side runs, and so does `CNS_CONV_ISA` (`avx2`, `none`) when `CNS_SIMD` is
//! unset, as it caps the convolutions.
//!
//! Only what the closure inlines is compiled for the wider set: call it around the innermost
//! work of one thread (a rayon task's body), never around a rayon call.

use std::sync::OnceLock;

/// A vector instruction set the element-wise loops are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Level {
    /// AVX-512F/BW/DQ/VL with AVX2 and FMA (16 f32 lanes).
    Avx512,
    /// AVX2 + FMA (8 f32 lanes).
    Avx2,
    /// The build's baseline (SSE2 on x86-64).
    Base,
}

impl Level {
    /// Every level this CPU runs, best first (always ends with [`Level::Base`]; detected
    /// once).
    pub(crate) fn available() -> &'static [Level] {
        static AVAILABLE: OnceLock<Vec<Level>> = OnceLock::new();
        AVAILABLE.get_or_init(|| {
            let mut levels = Vec::new();
            #[cfg(target_arch = "x86_64")]
            {
                use std::arch::is_x86_feature_detected as has;
                let avx2 = has!("avx2") && has!("fma");
                if avx2
                    && has!("avx512f")
                    && has!("avx512bw")
                    && has!("avx512dq")
                    && has!("avx512vl")
                {
                    levels.push(Level::Avx512);
                }
                if avx2 {
                    levels.push(Level::Avx2);
                }
            }
            levels.push(Level::Base);
            levels
        })
    }
}

/// The level of this process: the best available, capped by `CNS_SIMD` or else
/// `CNS_CONV_ISA` (read once).
pub(crate) fn level() -> Level {
    static LEVEL: OnceLock<Level> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let var = std::env::var("CNS_SIMD").or_else(|_| std::env::var("CNS_CONV_ISA"));
        let cap = match var.as_deref() {
            Ok("avx2") => Level::Avx2,
            Ok("none" | "base") => Level::Base,
            _ => Level::Avx512,
        };
        Level::available()
            .iter()
            .copied()
            .find(|&l| match cap {
                Level::Avx512 => true,
                Level::Avx2 => l != Level::Avx512,
                Level::Base => l == Level::Base,
            })
            .unwrap_or(Level::Base)
    })
}

/// Runs `f` compiled for `level`, or for the baseline when this CPU lacks `level`.
#[inline(always)]
#[allow(unsafe_code)]
pub(crate) fn run_at<R>(level: Level, f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    match level {
        Level::Avx512 if Level::available().contains(&Level::Avx512) => {
            // SAFETY: the CPU has every feature `avx512` enables (checked just above).
            return unsafe { avx512(f) };
        }
        Level::Avx2 if Level::available().contains(&Level::Avx2) => {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { avx2(f) };
        }
        _ => {}
    }
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma")]
fn avx512<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_level_computes_the_same_sum() {
        let x: Vec<f32> = (0..1000).map(|i| (i as f32 * 0.37).sin()).collect();
        let sum = |l| run_at(l, || x.iter().map(|&v| f64::from(v)).sum::<f64>());
        let base = sum(Level::Base);
        for &l in Level::available() {
            assert!((sum(l) - base).abs() < 1e-9, "{l:?}");
        }
        assert!(Level::available().contains(&level()));
        assert_eq!(Level::available().last(), Some(&Level::Base));
    }
}
