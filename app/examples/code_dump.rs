//! Writes the encoder's codes and the normalised coarse volumes of both splits as raw
//! little-endian f32 (`train_z.f32`, `train_x0.f32`, `valid_z.f32`, `valid_x0.f32`, their
//! sizes in `meta.json`), for
//! `tools/probe/code_information.py` (how much of the shape a code carries). Made from the
//! research-licensed data: write them outside the repository.
//! `cargo run --release -p cns-edit --example code_dump -- assets/models/bench /tmp/codes ../shared/data`
use std::io::Write;

use anyhow::{Context, Result};
use cns_edit_app::cli::dataset::ValidationArgs;
use cns_edit_engine::candle_core::{Device, Tensor};

fn write_f32(file: &mut std::fs::File, t: &Tensor) -> Result<()> {
    let values = t.flatten_all()?.to_vec1::<f32>()?;
    let bytes: Vec<u8> = values.iter().flat_map(|f| f.to_le_bytes()).collect();
    Ok(file.write_all(&bytes)?)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(2).context("usage: code_dump MODEL OUT [DATA]")?);
    std::fs::create_dir_all(&out)?;
    let v = ValidationArgs {
        model: args.get(1).map(Into::into),
        data: args.get(3).map_or("../shared/data", String::as_str).into(),
        cache: None,
        limit: None,
        max_shapes: None,
    }
    .load()?;
    let model = &v.model;
    let [channels, size, _, _] = model.coarse_shape();
    let meta = serde_json::json!({
        "z_dim": model.config.unet.z_dim,
        "channels": channels,
        "size": size,
        "train": v.dataset.train().ids().len(),
        "valid": v.dataset.validation().ids().len(),
    });
    std::fs::write(out.join("meta.json"), meta.to_string())?;
    for (name, split) in [
        ("train", v.dataset.train()),
        ("valid", v.dataset.validation()),
    ] {
        let mut codes = std::fs::File::create(out.join(format!("{name}_z.f32")))?;
        let mut volumes = std::fs::File::create(out.join(format!("{name}_x0.f32")))?;
        for i in 0..split.ids().len() {
            let x0 = model.x0_from_raw(split.coarse(i), &Device::Cpu)?;
            write_f32(&mut codes, &model.encode(&x0)?)?;
            write_f32(&mut volumes, &x0)?;
        }
        println!(
            "{name}: {} shapes, z {}, x0 {:?}",
            split.ids().len(),
            model.config.unet.z_dim,
            model.coarse_shape()
        );
    }
    Ok(())
}
