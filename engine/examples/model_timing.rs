//! Rough timings of the default U-Net (development aid until the `bench` command lands):
//! `cargo run --release -p cns-edit-engine --example model_timing -- 16 32`
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use cns_edit_engine::model::{UNet, UNetConfig, flops};
use std::time::Instant;

fn main() -> candle_core::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(16);
    let mc: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(32);
    let dev = Device::Cpu;
    let levels: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(4);
    let res: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(3);
    let mut mult = vec![1, 2, 2, 2];
    mult.truncate(levels);
    let blocks = levels * (res + 1);
    let cfg = UNetConfig {
        in_channels: 8,
        model_channels: mc,
        channel_mult: mult,
        num_res_blocks: res,
        time_embed_dim: 4 * mc,
        feature_block: blocks - 4,
        ..UNetConfig::default()
    };
    let varmap = VarMap::new();
    UNet::new(VarBuilder::from_varmap(&varmap, DType::F32, &dev), &cfg)?;
    let tensors = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("lock".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    let net = UNet::new(VarBuilder::from_tensors(tensors, DType::F32, &dev), &cfg)?;
    let x = Tensor::randn(0f32, 1.0, (1, 8, n, n, n), &dev)?;
    let t = Tensor::new(&[200f32], &dev)?;
    let z = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, cfg.z_dim), &dev)?)?;
    let f = flops::unet_flops(&cfg, n);
    for _ in 0..2 {
        net.forward(&x, &t, z.as_tensor())?;
    }
    let reps = 5;
    let s = Instant::now();
    for _ in 0..reps {
        net.forward(&x, &t, z.as_tensor())?;
    }
    let fwd = s.elapsed().as_secs_f64() / reps as f64;
    let s = Instant::now();
    for _ in 0..reps {
        let cut = net.features(&x, &t, z.as_tensor(), cfg.feature_block)?;
        let g = cut.features.abs()?.sum_all()?.backward()?;
        let _ = g.get(z.as_tensor());
    }
    let fb = s.elapsed().as_secs_f64() / reps as f64;
    println!(
        "n={n} mc={mc} levels={levels} res={res}: forward {:.1} ms ({:.2} GFLOP, {:.1} GFLOP/s); features+backward {:.1} ms (features {:.2} GFLOP)",
        fwd * 1e3,
        f.total() / 1e9,
        f.total() / fwd / 1e9,
        fb * 1e3,
        f.features(cfg.feature_block) / 1e9
    );
    Ok(())
}
