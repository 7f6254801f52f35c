//! The shape model's passes at batch 1 against the machine's own matmul rate (issue 3 item 5):
//! one U-Net forward, one `features` pass + backward to z (an edit step), the encoder, the
//! detail decoder and one DDIM decode from t = 200, each with time, FLOPs and GFLOP/s.
//!
//! `cargo bench -p cns-edit-engine --bench model` (a plain `main`; `-- --steps N` sets the
//! DDIM decode's steps, default 10). Weights are random (seeded): speed does not depend on them.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{DType, Device, Module, Result, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use cns_edit_engine::diffusion::{NoiseSchedule, SeededRng, randn};
use cns_edit_engine::model::flops;
use cns_edit_engine::model::weights::{ModelConfig, ShapeModel};

/// Best wall time of `reps` runs of `f`, in seconds.
fn best_of(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let start = Instant::now();
        f()?;
        best = best.min(start.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn matmul_rate(dev: &Device) -> Result<f64> {
    let a = Tensor::randn(0f32, 1.0, (1024, 1024), dev)?;
    let b = Tensor::randn(0f32, 1.0, (1024, 1024), dev)?;
    let secs = best_of(10, || a.matmul(&b).map(|_| ()))?;
    Ok(2.0 * 1024f64.powi(3) / secs / 1e9)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args
        .iter()
        .position(|a| a == "--steps")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let dev = Device::Cpu;
    let cfg = ModelConfig::default();
    // Build once with a VarMap, then again from detached copies: weights as constants, the way
    // a loaded model holds them, so backward passes reach z only.
    let varmap = VarMap::new();
    ShapeModel::from_var_builder(
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
        cfg.clone(),
    )?;
    let tensors: HashMap<String, Tensor> = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned weight map".into()))?
        .iter()
        .map(|(k, v)| Ok((k.clone(), (v.as_tensor().detach().randn_like(0.0, 0.05))?)))
        .collect::<Result<_>>()?;
    let model = ShapeModel::from_var_builder(
        VarBuilder::from_tensors(tensors, DType::F32, &dev),
        cfg.clone(),
    )?;

    let n = 16;
    let c = cfg.unet.in_channels;
    let mut rng = SeededRng::new(1);
    let x = randn(&mut rng, (1, c, n, n, n), DType::F32, &dev)?;
    let t = Tensor::new(&[200f32], &dev)?;
    let z = Var::from_tensor(&randn(&mut rng, (1, cfg.unet.z_dim), DType::F32, &dev)?)?;
    let detail_in = randn(&mut rng, (1, 1, 2 * n, 2 * n, 2 * n), DType::F32, &dev)?;
    let schedule = NoiseSchedule::new(cfg.schedule).map_err(candle_core::Error::wrap)?;

    let unet_f = flops::unet_flops(&cfg.unet, n);
    let j = cfg.unet.feature_block;
    let rate = matmul_rate(&dev)?;
    let reps = 7;
    let forward = best_of(reps, || {
        model.unet.forward(&x, &t, z.as_tensor()).map(|_| ())
    })?;
    let edit_step = best_of(reps, || {
        let cut = model.unet.features(&x, &t, z.as_tensor(), j)?;
        let grads = cut.features.abs()?.sum_all()?.backward()?;
        grads
            .get(z.as_tensor())
            .map(|_| ())
            .ok_or_else(|| candle_core::Error::Msg("no grad".into()))
    })?;
    let encoder = best_of(reps, || model.encoder.forward(&x).map(|_| ()))?;
    let detail = best_of(reps, || model.detail.forward(&detail_in).map(|_| ()))?;
    let decode = best_of(2, || {
        let mut drng = SeededRng::new(2);
        schedule
            .ddim_sample(
                |xt, ti| {
                    let tt = Tensor::new(&[ti as f32], &dev)?;
                    model.unet.forward(xt, &tt, z.as_tensor())
                },
                &x,
                200,
                steps,
                0.0,
                &mut drng,
            )
            .map(|_| ())
    })?;

    // An edit step: `features` forward, plus a backward that costs about twice the forward
    // FLOPs of the blocks it passes through (input gradients only).
    let edit_flops = 3.0 * unet_f.features(j);
    let rows = [
        ("U-Net forward", forward, unet_f.total()),
        ("features(J) + backward to z", edit_step, edit_flops),
        ("encoder", encoder, flops::encoder_flops(&cfg.encoder, n)),
        (
            "detail decoder (32^3)",
            detail,
            flops::detail_flops(&cfg.detail, 2 * n),
        ),
        (
            "DDIM decode from t=200",
            decode,
            steps as f64 * unet_f.total(),
        ),
    ];
    println!(
        "default model: U-Net width {}, multipliers {:?}, {} res blocks, F = output block {j}; coarse {n}^3 x {c}",
        cfg.unet.model_channels, cfg.unet.channel_mult, cfg.unet.num_res_blocks
    );
    println!("f32 matmul 1024^3: {rate:.1} GFLOP/s (2 threads)");
    println!(
        "{:<30} {:>10} {:>10} {:>10} {:>8}",
        "pass (batch 1)", "ms", "GFLOP", "GFLOP/s", "/matmul"
    );
    for (name, secs, f) in rows {
        let achieved = f / secs / 1e9;
        println!(
            "{name:<30} {:>10.1} {:>10.2} {:>10.1} {:>8.2}",
            secs * 1e3,
            f / 1e9,
            achieved,
            achieved / rate
        );
    }
    println!(
        "DDIM decode: {steps} steps. Edit of 30 steps + decode + detail: {:.2} s",
        30.0 * edit_step + decode + detail
    );
    Ok(())
}
