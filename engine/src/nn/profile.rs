//! Where a pass's time goes, by kind of op: the engine's own CPU kernels (conv3d forward and
//! its two gradients, group norm forward and backward, the 2x resampling, SiLU, the
//! convolutions' bias) and the model's attention blocks time themselves into process-wide
//! counters while profiling is on ([`enable`]); everything else candle runs (element-wise
//! ops, matmuls outside attention, concatenations, copies, reductions, gradient sums, the
//! optimiser) is what the caller's wall time leaves. Off by
//! default: then a timed op costs one relaxed atomic load. The model benchmark prints the
//! table for a training step and an edit step.
//!
//! The counters are global, so profile one pass at a time (the benchmark runs alone).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A kind of timed op.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpKind {
    /// `conv3d` forward (direct kernel or im2col + gemm).
    ConvForward,
    /// `conv3d` input gradient.
    ConvInputGrad,
    /// `conv3d` weight gradient.
    ConvWeightGrad,
    /// Group norm forward (fused statistics, normalisation and affine; with the SiLU and the
    /// per-sample affine where they are fused in, `GroupNorm::forward_silu`).
    GroupNormForward,
    /// Group norm backward (input, scale and shift gradients; through the SiLU where fused).
    GroupNormBackward,
    /// Nearest 2x upsampling and 2x average/sum pooling, forward and backward.
    Resample,
    /// SiLU, forward and backward ([`crate::nn::silu`]).
    Silu,
    /// The convolutions' per-channel bias, forward and gradient ([`crate::nn::add_channel_bias`]).
    Bias,
    /// The attention proper of a self-attention block's forward (the q-k and weights-v
    /// matmuls, the softmax, the layout copies; its norm and 1x1 convolutions count as such,
    /// its backward runs as candle ops and counts as "other").
    AttentionForward,
}

impl OpKind {
    /// Every kind, in report order.
    pub const ALL: [OpKind; 9] = [
        Self::ConvForward,
        Self::ConvInputGrad,
        Self::ConvWeightGrad,
        Self::GroupNormForward,
        Self::GroupNormBackward,
        Self::Resample,
        Self::Silu,
        Self::Bias,
        Self::AttentionForward,
    ];

    /// The row label.
    pub fn label(self) -> &'static str {
        match self {
            Self::ConvForward => "conv3d forward",
            Self::ConvInputGrad => "conv3d input grad",
            Self::ConvWeightGrad => "conv3d weight grad",
            Self::GroupNormForward => "group norm (+ SiLU) forward",
            Self::GroupNormBackward => "group norm (+ SiLU) backward",
            Self::Resample => "resample (up/pool)",
            Self::Silu => "SiLU forward + backward",
            Self::Bias => "conv bias forward + grad",
            Self::AttentionForward => "attention forward",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

static ENABLED: AtomicBool = AtomicBool::new(false);
static NANOS: [AtomicU64; 9] = [const { AtomicU64::new(0) }; 9];
static CALLS: [AtomicU64; 9] = [const { AtomicU64::new(0) }; 9];

/// Turns the counters on or off (they keep their values).
pub fn enable(on: bool) {
    ENABLED.store(on, Ordering::Relaxed);
}

/// Sets every counter to zero.
pub fn reset() {
    for (n, c) in NANOS.iter().zip(&CALLS) {
        n.store(0, Ordering::Relaxed);
        c.store(0, Ordering::Relaxed);
    }
}

/// The time and call count of each kind since the last [`reset`], in report order.
pub fn snapshot() -> Vec<(OpKind, Duration, u64)> {
    OpKind::ALL
        .iter()
        .map(|&k| {
            (
                k,
                Duration::from_nanos(NANOS[k.index()].load(Ordering::Relaxed)),
                CALLS[k.index()].load(Ordering::Relaxed),
            )
        })
        .collect()
}

/// Times its scope as one op of `kind` when profiling is on (see [`timer`]).
pub struct Timer {
    kind: OpKind,
    start: Option<Instant>,
}

/// Starts timing one op of `kind`; the time is counted when the returned guard drops.
pub fn timer(kind: OpKind) -> Timer {
    Timer {
        kind,
        start: ENABLED.load(Ordering::Relaxed).then(Instant::now),
    }
}

impl Drop for Timer {
    fn drop(&mut self) {
        if let Some(start) = self.start {
            let nanos = start.elapsed().as_nanos().min(u128::from(u64::MAX)) as u64;
            NANOS[self.kind.index()].fetch_add(nanos, Ordering::Relaxed);
            CALLS[self.kind.index()].fetch_add(1, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn counters_see_the_kernels_only_while_enabled() {
        let dev = Device::Cpu;
        let x = Tensor::ones((1, 2, 6, 6, 6), candle_core::DType::F32, &dev).expect("x");
        let w = Tensor::ones((4, 2, 3, 3, 3), candle_core::DType::F32, &dev).expect("w");
        let run = || {
            crate::nn::conv3d(&x, &w, crate::nn::Conv3dConfig::same(3)).expect("conv");
        };
        // No other test turns the counters on: off, a timer measures nothing.
        assert!(timer(OpKind::Resample).start.is_none(), "off by default");
        let conv = || snapshot()[OpKind::ConvForward.index()].2;
        let before = conv();
        enable(true);
        assert!(timer(OpKind::Resample).start.is_some());
        run();
        run();
        enable(false);
        assert!(conv() >= before + 2, "{} -> {} calls", before, conv());
        assert!(timer(OpKind::Resample).start.is_none());
        reset();
        assert!(snapshot().iter().all(|(_, t, c)| *c == 0 && t.is_zero()));
    }
}
