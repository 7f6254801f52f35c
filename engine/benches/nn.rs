//! `engine::nn` throughput against the machine's own matmul rate.
//!
//! `cargo bench -p cns-edit-engine --bench nn` (a plain `main`, `harness = false`; add
//! `-- --rounds N` for more rounds, `-- --filter TEXT` to run only the convolution rows whose
//! label contains TEXT, e.g. `U-Net`, and skip the memory-bound layers; `-- --memory` to run
//! only the memory-bound layers). Target (issue: conv3d): the forward and the backward
//! (input and weight gradients) of each U-Net convolution shape run at >= 0.6 of the f32
//! 1024^3 matmul rate. Each row interleaves rounds of {matmul, forward, backward} and keeps the
//! best time of each, so the other processes on the 2 shared cores skew the ratio less.
//!
//! FLOPs count 2 per multiply-add: forward `2 b o c k^3 d'h'w'`, backward twice that.

use std::time::Instant;

use candle_core::{Device, Module, Result, Tensor, Var};
use cns_edit_engine::nn::{
    Conv3dConfig, GroupNorm, GroupNormConfig, avg_pool2x, conv3d, silu, upsample_nearest2x,
};

/// One convolution shape.
struct Case {
    label: &'static str,
    batch: usize,
    c_in: usize,
    c_out: usize,
    size: usize,
    k: usize,
    cfg: Conv3dConfig,
}

const fn case(
    label: &'static str,
    batch: usize,
    c_in: usize,
    c_out: usize,
    size: usize,
    k: usize,
    stride: usize,
) -> Case {
    Case {
        label,
        batch,
        c_in,
        c_out,
        size,
        k,
        cfg: Conv3dConfig {
            padding: k / 2,
            stride,
        },
    }
}

const CASES: &[Case] = &[
    case("3^3", 1, 32, 32, 16, 3, 1),
    case("3^3", 1, 64, 64, 16, 3, 1),
    case("3^3", 1, 64, 64, 32, 3, 1),
    case("3^3", 1, 32, 32, 32, 3, 1),
    case("3^3", 1, 128, 128, 8, 3, 1),
    case("3^3", 8, 32, 32, 16, 3, 1),
    case("3^3", 8, 64, 64, 16, 3, 1),
    case("3^3", 8, 128, 128, 8, 3, 1),
    case("3^3", 8, 128, 128, 4, 3, 1),
    case("3^3 s2", 1, 64, 64, 16, 3, 2),
    case("3^3 s2", 8, 64, 64, 16, 3, 2),
    case("1^3", 8, 64, 128, 16, 1, 1),
    case("1^3", 1, 128, 64, 8, 1, 1),
    // The default U-Net's own shapes (width 16, multipliers 1, 2, 2, 8 channels at 16^3).
    case("U-Net in 3^3", 1, 8, 16, 16, 3, 1),
    case("U-Net 3^3", 1, 16, 16, 16, 3, 1),
    case("U-Net 3^3", 8, 16, 16, 16, 3, 1),
    case("U-Net 3^3", 1, 48, 16, 16, 3, 1),
    case("U-Net 3^3", 1, 32, 32, 8, 3, 1),
    case("U-Net 3^3", 8, 32, 32, 8, 3, 1),
    case("U-Net 3^3", 8, 32, 32, 4, 3, 1),
    case("U-Net 3^3 s2", 1, 16, 16, 16, 3, 2),
    case("U-Net 3^3 s2", 8, 16, 16, 16, 3, 2),
    case("U-Net 1^3", 1, 48, 16, 16, 1, 1),
    // The detail decoder's (width 16 at 32^3), at the training batch and the editor's.
    case("Detail 3^3", 8, 16, 16, 32, 3, 1),
    case("Detail 3^3", 1, 16, 16, 32, 3, 1),
    case("Detail in 3^3", 8, 1, 16, 32, 3, 1),
    case("Detail out 3^3", 8, 16, 7, 32, 3, 1),
];

fn seconds(f: impl FnOnce() -> Result<()>) -> Result<f64> {
    let t = Instant::now();
    f()?;
    Ok(t.elapsed().as_secs_f64())
}

fn main() -> Result<()> {
    cns_edit_engine::allocator::tune();
    cns_edit_engine::threads::configure();
    // On a rayon worker, as the editor's engine thread runs its jobs and the CLI its command.
    cns_edit_engine::threads::on_pool(run)
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let rounds = args
        .iter()
        .position(|a| a == "--rounds")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(7usize);
    let filter = args
        .iter()
        .position(|a| a == "--filter")
        .and_then(|i| args.get(i + 1))
        .cloned();
    if args.iter().any(|a| a == "--memory") {
        return memory_bound(rounds);
    }
    let dev = Device::Cpu;
    let n = 1024;
    let a = Tensor::randn(0f32, 1., (n, n), &dev)?;
    let b = Tensor::randn(0f32, 1., (n, n), &dev)?;
    let matmul = || seconds(|| a.matmul(&b).map(|_| ()));
    let matmul_flops = 2.0 * (n * n * n) as f64;
    let mut best_matmul = f64::INFINITY;
    for _ in 0..10 {
        best_matmul = best_matmul.min(matmul()?);
    }
    println!(
        "f32 matmul 1024^3: {:.1} GFLOP/s (best of 10), {} threads",
        matmul_flops / best_matmul / 1e9,
        rayon::current_num_threads()
    );
    let start = Instant::now();
    let mut rows = Vec::new();
    for c in CASES
        .iter()
        .filter(|c| filter.as_ref().is_none_or(|f| c.label.contains(f.as_str())))
    {
        let x = Var::from_tensor(&Tensor::randn(
            0f32,
            1.,
            (c.batch, c.c_in, c.size, c.size, c.size),
            &dev,
        )?)?;
        let w = Var::from_tensor(&Tensor::randn(
            0f32,
            0.05,
            (c.c_out, c.c_in, c.k, c.k, c.k),
            &dev,
        )?)?;
        let out = (c.size + 2 * c.cfg.padding - c.k) / c.cfg.stride + 1;
        let flops = 2.0 * (c.batch * c.c_out * c.c_in * c.k.pow(3) * out.pow(3)) as f64;
        // The input as a plain tensor: its backward is the weight gradient alone.
        let x_const = x.as_tensor().detach();
        let (mut t_mm, mut t_fwd, mut t_bwd) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut t_dw = f64::INFINITY;
        // Round 0 warms up (thread pool, scratch buffers) and is not counted.
        for round in 0..=rounds {
            let mm = matmul()?;
            let mut y = None;
            let fwd = seconds(|| {
                y = Some(conv3d(&x, &w, c.cfg)?);
                Ok(())
            })?;
            let Some(y) = y else { continue };
            let bwd = seconds(|| {
                let grads = y.backward()?;
                if grads.get(&x).is_none() || grads.get(&w).is_none() {
                    candle_core::bail!("missing gradient");
                }
                Ok(())
            })?;
            let y_w = conv3d(&x_const, &w, c.cfg)?;
            let dw = seconds(|| y_w.backward().map(|_| ()))?;
            if round > 0 {
                t_mm = t_mm.min(mm);
                t_fwd = t_fwd.min(fwd);
                t_bwd = t_bwd.min(bwd);
                t_dw = t_dw.min(dw);
            }
        }
        best_matmul = best_matmul.min(t_mm);
        rows.push((
            c,
            matmul_flops / t_mm,
            flops / t_fwd,
            2.0 * flops / t_bwd,
            flops / t_dw,
        ));
    }
    let best = matmul_flops / best_matmul;
    println!(
        "{:<7} {:>2} {:>8} {:>5} | {:>6} | {:>6} {:>5} {:>5} | {:>6} {:>5} {:>5} | {:>6} {:>5}",
        "conv",
        "b",
        "c->o",
        "size",
        "matmul",
        "fwd",
        "/row",
        "/best",
        "bwd",
        "/row",
        "/best",
        "dW",
        "/row"
    );
    for (c, mm, fwd, bwd, dw) in rows {
        println!(
            "{:<7} {:>2} {:>8} {:>5} | {:>6.1} | {:>6.1} {:>5.2} {:>5.2} | {:>6.1} {:>5.2} {:>5.2} | {:>6.1} {:>5.2}",
            c.label,
            c.batch,
            format!("{}->{}", c.c_in, c.c_out),
            format!("{}^3", c.size),
            mm / 1e9,
            fwd / 1e9,
            fwd / mm,
            fwd / best,
            bwd / 1e9,
            bwd / mm,
            bwd / best,
            dw / 1e9,
            dw / mm,
        );
    }
    println!(
        "GFLOP/s, best of {rounds} interleaved rounds (bwd: both gradients; dW: the weight \
         gradient alone). /row: ratio to the matmul measured in the same row's rounds; /best: to \
         the best matmul of the run ({:.1} GFLOP/s). {:.0} s",
        best / 1e9,
        start.elapsed().as_secs_f64()
    );
    if filter.is_some() {
        return Ok(());
    }
    memory_bound(rounds)
}

/// A layer under test.
type Layer<'a> = dyn Fn(&Tensor) -> Result<Tensor> + 'a;

/// The memory-bound layers: milliseconds per call (best of `rounds`), forward and backward.
fn memory_bound(rounds: usize) -> Result<()> {
    let dev = Device::Cpu;
    println!(
        "\n{:<22} {:>2} {:>4} {:>5} | {:>8} {:>8}",
        "layer", "b", "c", "size", "fwd ms", "bwd ms"
    );
    // The detail decoder's activations at batch 8 and 1, the U-Net's first two levels at batch
    // 1 (a decode's calls), then wider volumes.
    for &(b, c, n) in &[
        (8usize, 16usize, 32usize),
        (1, 16, 32),
        (1, 16, 16),
        (1, 32, 8),
        (1, 64, 32),
        (8, 64, 16),
        (8, 128, 8),
    ] {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1., (b, c, n, n, n), &dev)?)?;
        let weight = Var::from_tensor(&Tensor::ones(c, candle_core::DType::F32, &dev)?)?;
        let bias = Var::from_tensor(&Tensor::zeros(c, candle_core::DType::F32, &dev)?)?;
        let gn = GroupNorm::new(
            weight.as_tensor().clone(),
            bias.as_tensor().clone(),
            GroupNormConfig {
                num_groups: 8,
                eps: 1e-5,
            },
        )?;
        let layers: [(&str, &Layer); 6] = [
            ("group_norm (8 groups)", &|t| gn.forward(t)),
            ("silu", &|t| silu(t)),
            ("group_norm, silu", &|t| silu(&gn.forward(t)?)),
            ("group_norm+silu fused", &|t| gn.forward_silu(t)),
            ("upsample_nearest2x", &|t| upsample_nearest2x(t)),
            ("avg_pool2x", &|t| avg_pool2x(t)),
        ];
        for (name, f) in layers {
            let (mut t_fwd, mut t_bwd) = (f64::INFINITY, f64::INFINITY);
            for round in 0..=rounds {
                let mut y = None;
                let fwd = seconds(|| {
                    y = Some(f(x.as_tensor())?);
                    Ok(())
                })?;
                let Some(y) = y else { continue };
                let bwd = seconds(|| y.backward().map(|_| ()))?;
                if round > 0 {
                    t_fwd = t_fwd.min(fwd);
                    t_bwd = t_bwd.min(bwd);
                }
            }
            println!(
                "{name:<22} {b:>2} {c:>4} {:>5} | {:>8.2} {:>8.2}",
                format!("{n}^3"),
                t_fwd * 1e3,
                t_bwd * 1e3
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    /// Runs the benchmark while cargo still builds this file as a libtest harness:
    /// `cargo test -p cns-edit-engine --bench nn -- --ignored --nocapture`.
    #[test]
    #[ignore = "benchmark"]
    fn run() -> candle_core::Result<()> {
        super::main()
    }
}
