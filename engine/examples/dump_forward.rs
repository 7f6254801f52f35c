//! Dumps the inputs and outputs of one deterministic forward pass of every network of a model
//! folder, for the PyTorch port's parity check (`tools/gpu/parity.py`) and for the round trip
//! of GPU-trained weights back into the engine.
//!
//! `cargo run -p cns-edit-engine --example dump_forward -- MODEL_DIR OUT_DIR`
//!
//! Writes `OUT_DIR/forward.safetensors` (f32) with
//! - `x`: `[2, in, n, n, n]` values in [-1.5, 1.5) from a fixed LCG (n: the coarse size),
//! - `t`: `[2]` timesteps 200 and 731,
//! - `z`: `encoder(x)`, `[2, z_dim]`,
//! - `eps`: `unet.forward(x, t, z)`,
//! - `features`: `unet.features(x, t, z, feature_block).features`,
//! - `detail_in`: `[1, detail.in, 2n, 2n, 2n]` LCG values, `detail_out`: `detail(detail_in)`,
//! - `sketch`: `sketch(z)`, when the model has a sketch,
//!
//! and `OUT_DIR/summary.json` (shapes, feature block, mean absolute values).

use std::collections::HashMap;
use std::path::PathBuf;

use cns_edit_engine::candle_core::{Device, Module, Tensor};
use cns_edit_engine::model::ShapeModel;

/// `n` values in `[-amp, amp)` from a 64-bit LCG (the same generator as the layer tests).
fn lcg_values(n: usize, seed: u64, amp: f32) -> Vec<f32> {
    let step = |s: u64| {
        s.wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407)
    };
    let mut s = step(seed);
    (0..n)
        .map(|_| {
            s = step(s);
            let unit = (s >> 11) as f64 / (1u64 << 53) as f64;
            ((unit * 2.0 - 1.0) * f64::from(amp)) as f32
        })
        .collect()
}

fn mean_abs(t: &Tensor) -> Result<f32, Box<dyn std::error::Error>> {
    Ok(t.abs()?.mean_all()?.to_scalar::<f32>()?)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(model_dir), Some(out_dir)) = (args.get(1), args.get(2)) else {
        return Err("usage: dump_forward MODEL_DIR OUT_DIR".into());
    };
    let device = Device::Cpu;
    let model = ShapeModel::load(&PathBuf::from(model_dir), &device)?;
    let cfg = &model.config;
    let n = cfg.representation.resolution >> cfg.representation.levels;
    let c = cfg.unet.in_channels;
    let batch = 2;

    let x = Tensor::from_vec(
        lcg_values(batch * c * n * n * n, 1, 1.5),
        (batch, c, n, n, n),
        &device,
    )?;
    let t = Tensor::new(&[200f32, 731.0], &device)?;
    let z = model.encoder.forward(&x)?;
    let eps = model.unet.forward(&x, &t, &z)?;
    let block = cfg.unet.feature_block;
    let features = model.unet.features(&x, &t, &z, block)?.features;
    let dn = 2 * n;
    let dc = cfg.detail.in_channels;
    let detail_in = Tensor::from_vec(
        lcg_values(dc * dn * dn * dn, 2, 1.0),
        (1, dc, dn, dn, dn),
        &device,
    )?;
    let detail_out = model.detail.forward(&detail_in)?;

    let sketch = match &model.sketch {
        Some(sketch) => Some(sketch.forward(&z)?),
        None => None,
    };
    let mut tensors: HashMap<String, Tensor> = [
        ("x", &x),
        ("t", &t),
        ("z", &z),
        ("eps", &eps),
        ("features", &features),
        ("detail_in", &detail_in),
        ("detail_out", &detail_out),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.clone()))
    .collect();
    if let Some(sketch) = sketch {
        tensors.insert("sketch".into(), sketch);
    }
    let out = PathBuf::from(out_dir);
    std::fs::create_dir_all(&out)?;
    cns_edit_engine::candle_core::safetensors::save(&tensors, out.join("forward.safetensors"))?;

    let mut summary = serde_json::Map::new();
    summary.insert("model_dir".into(), model_dir.as_str().into());
    summary.insert("feature_block".into(), block.into());
    for (name, tensor) in &tensors {
        summary.insert(
            name.clone(),
            serde_json::json!({ "shape": tensor.dims(), "mean_abs": mean_abs(tensor)? }),
        );
    }
    let text = serde_json::to_string_pretty(&serde_json::Value::Object(summary))?;
    std::fs::write(out.join("summary.json"), &text)?;
    println!("{text}");
    Ok(())
}
