//! Writes the detail decoder's training data of a prepared dataset split as one safetensors
//! file, for the PyTorch twin (`tools/gpu/train.py --detail-pack FILE --only-detail`): exactly
//! the input and target that `engine::train::bench_set::SplitTrainingSet` gives the Rust
//! trainer, stored as f16.
//!
//! `cargo run -p cns-edit-engine --example detail_pack -- CACHE_DIR MODEL_DIR OUT.safetensors
//! [--split train|validation] [--data DIR] [--max N]`
//!
//! `CACHE_DIR` is the cache root (`~/.cache/cns-edit`); the dataset is the model's category
//! (`config.json`'s `category`: ShapeNet benches or ModelNet10 chairs), with the same split
//! as `cns-edit train` uses for it.
//!
//! - `detail_input`: `[N, 1, 32, 32, 32]`, the coarse reconstruction one level up (scaled as
//!   the decoder expects, see `data::representation::detail_input_scale`);
//! - `detail_target`: `[N, 7, 32, 32, 32]`, that level's detail bands, normalised with the
//!   dataset's `fine_norm`;
//! - `coarse_norm` / `fine_norm` checks: the model's statistics must equal the dataset's.
//!
//! The output is derived from research-licensed data: write it outside the repository (e.g.
//! `/work/gpu_pack/`).

use std::collections::HashMap;
use std::path::PathBuf;

use cns_edit_engine::candle_core::{DType, Device, Tensor};
use cns_edit_engine::data::{BenchDataset, DatasetOptions};
use cns_edit_engine::model::weights::load_config;
use cns_edit_engine::train::TrainingSet;
use cns_edit_engine::train::bench_set::SplitTrainingSet;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(cache), Some(model_dir), Some(out)) = (args.get(1), args.get(2), args.get(3)) else {
        return Err("usage: detail_pack CACHE_DIR MODEL_DIR OUT.safetensors [--split train|validation] [--data DIR] [--max N]".into());
    };
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let split_name = flag("--split").unwrap_or_else(|| "train".into());
    let data = flag("--data").map_or_else(
        || PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data")),
        PathBuf::from,
    );
    let max_shapes = flag("--max").map(|v| v.parse::<usize>()).transpose()?;
    let config = load_config(&PathBuf::from(model_dir))?;
    let chairs = config.category == "chair";
    let options = DatasetOptions {
        max_shapes,
        ..DatasetOptions::for_category(&config.category)
    };
    let cache = PathBuf::from(cache);
    let dataset = if chairs {
        BenchDataset::prepare_chairs(
            &data.join("modelnet10-chair").join("chair.npy.gz"),
            &cache,
            &config.representation,
            &options,
            &|_, _| {},
        )?
    } else {
        BenchDataset::prepare_with(
            &data.join("shapenet-bench"),
            &cache,
            &config.representation,
            &options,
            &|_, _| {},
        )?
    };
    if config.coarse_norm.as_ref() != Some(dataset.coarse_norm())
        || config.fine_norm != dataset.fine_norm()
    {
        return Err("the model's normalisation differs from this dataset's".into());
    }
    let split = match split_name.as_str() {
        "train" => dataset.train(),
        "validation" => dataset.validation(),
        other => return Err(format!("unknown split {other:?}").into()),
    };
    let set = SplitTrainingSet::new(split, config.representation.clone(), true);
    let device = Device::Cpu;
    let (mut inputs, mut targets) = (Vec::new(), Vec::new());
    let all: Vec<usize> = (0..set.len()).collect();
    for chunk in all.chunks(64) {
        let batch = set.batch(chunk, &device)?;
        let (input, target) = batch.detail.ok_or("the training set gave no detail data")?;
        inputs.push(input.to_dtype(DType::F16)?);
        targets.push(target.to_dtype(DType::F16)?);
        eprint!("\r{} / {} shapes", chunk[chunk.len() - 1] + 1, set.len());
    }
    eprintln!();
    let tensors: HashMap<String, Tensor> = [
        ("detail_input".to_string(), Tensor::cat(&inputs, 0)?),
        ("detail_target".to_string(), Tensor::cat(&targets, 0)?),
    ]
    .into_iter()
    .collect();
    cns_edit_engine::candle_core::safetensors::save(&tensors, out)?;
    println!(
        "wrote {out}: {} {split_name} shapes, input {:?}, target {:?}",
        set.len(),
        tensors["detail_input"].dims(),
        tensors["detail_target"].dims()
    );
    Ok(())
}
