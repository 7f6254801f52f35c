//! Prepares (or loads from its cache) the bench dataset and prints what it holds: split sizes,
//! time taken, per-channel normalisation statistics, and how much of the validation TSDFs the
//! representation keeps (occupancy IoU of `decode(coarse, None)` and `decode(coarse, fine)`).
//!
//! `cargo run --release -p cns-edit-engine --example dataset_stats -- [CACHE_DIR] [--data DIR]
//! [--chairs] [--mirror] [--max N] [--profile N]`
//!
//! `--profile N` first times the stages of preparing one bench (read, TSDF, encode) over `N`
//! benches, one after another.
//!
//! `CACHE_DIR` defaults to `../.cache/cns-edit` beside the repository (never inside it); the
//! data to `../shared/data/shapenet-bench` (with `--chairs`:
//! `../shared/data/modelnet10-chair/chair.npy.gz`).

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use cns_edit_engine::data::{BenchDataset, DatasetOptions, Normalization, decode, npy};
use cns_edit_engine::geometry::{Volume, binvox, tsdf};
use cns_edit_engine::model::weights::RepresentationConfig;
use rayon::prelude::*;

const REPO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

fn print_norm(name: &str, norm: &Normalization) {
    println!("{name}:");
    println!(
        "  mean {}",
        norm.mean
            .iter()
            .map(|v| format!("{v:+.5}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "  std  {}",
        norm.std
            .iter()
            .map(|v| format!("{v:.5}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
}

/// Times reading, TSDF construction and encoding of the first `count` benches of `dir`.
fn profile_stages(
    dir: &std::path::Path,
    cfg: &RepresentationConfig,
    count: usize,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "binvox"))
        .collect();
    files.sort();
    let params = cfg.tsdf_params(cfg.resolution);
    let mut secs = [0.0f64; 4];
    for path in files.iter().take(count) {
        let t = Instant::now();
        let grid = binvox::read_binvox(path)?;
        secs[0] += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let frame = tsdf::voxel_frame(&grid).ok_or("empty bench")?;
        secs[1] += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let v = tsdf::tsdf_from_voxels(&grid, &frame, &params)?;
        secs[2] += t.elapsed().as_secs_f64();
        let t = Instant::now();
        cns_edit_engine::data::encode(&v, cfg)?;
        secs[3] += t.elapsed().as_secs_f64();
    }
    let n = count.min(files.len()).max(1) as f64;
    println!(
        "per bench (mean of {n}, with {} rayon threads): read {:.1} ms, voxel_frame {:.1} ms, \
         tsdf_from_voxels {:.1} ms, encode {:.1} ms",
        rayon::current_num_threads(),
        1e3 * secs[0] / n,
        1e3 * secs[1] / n,
        1e3 * secs[2] / n,
        1e3 * secs[3] / n
    );
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut cache_dir = PathBuf::from(REPO).join("../.cache/cns-edit");
    let mut data: Option<PathBuf> = None;
    let mut options = DatasetOptions::default();
    let mut chairs = false;
    let mut profile = 0usize;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--data" => data = Some(args.next().ok_or("--data needs a path")?.into()),
            "--chairs" => chairs = true,
            "--mirror" => options.mirror_x = true,
            "--profile" => profile = args.next().ok_or("--profile needs N")?.parse()?,
            "--max" => options.max_shapes = Some(args.next().ok_or("--max needs N")?.parse()?),
            other if other.starts_with("--") => return Err(format!("unknown flag {other}").into()),
            other => cache_dir = other.into(),
        }
    }
    let shared = PathBuf::from(REPO).join("../shared/data");
    let data = data.unwrap_or_else(|| {
        if chairs {
            shared.join("modelnet10-chair/chair.npy.gz")
        } else {
            shared.join("shapenet-bench")
        }
    });
    let cfg = RepresentationConfig::default();
    println!("data {}\ncache {}", data.display(), cache_dir.display());

    if profile > 0 && !chairs {
        profile_stages(&data, &cfg, profile)?;
    }

    let last = AtomicUsize::new(0);
    let progress = |done: usize, total: usize| {
        if done == total || done >= last.load(Ordering::Relaxed) + 100 {
            last.store(done, Ordering::Relaxed);
            eprintln!("  prepared {done} / {total}");
        }
    };
    let start = Instant::now();
    let ds = if chairs {
        BenchDataset::prepare_chairs(&data, &cache_dir, &cfg, &options, &progress)?
    } else {
        BenchDataset::prepare_with(&data, &cache_dir, &cfg, &options, &progress)?
    };
    let secs = start.elapsed().as_secs_f64();
    let (train, val) = (ds.train(), ds.validation());
    println!(
        "{} shapes: {} train records ({} mirrored), {} validation; {} in {secs:.1} s ({})",
        ds.shape_count(),
        train.len(),
        (0..train.len()).filter(|&i| train.is_mirrored(i)).count(),
        val.len(),
        if ds.from_cache() {
            "loaded from cache"
        } else {
            "computed"
        },
        ds.cache_folder()
            .canonicalize()
            .unwrap_or_else(|_| ds.cache_folder().to_path_buf())
            .display()
    );
    print_norm(
        "coarse channels (aaa, then level-2 aad ada add daa dad dda ddd)",
        ds.coarse_norm(),
    );
    for (k, norm) in ds.fine_norm().iter().enumerate() {
        print_norm(
            &format!("fine level {} channels (aad .. ddd)", cfg.levels - 1 - k),
            norm,
        );
    }

    // The validation TSDFs again, from the source.
    let start = Instant::now();
    let params = cfg.tsdf_params(cfg.resolution);
    let chair_grids = if chairs {
        Some(npy::chair_grids(&data)?)
    } else {
        None
    };
    let tsdf_of = |id: &str| -> Result<Volume, String> {
        let grid = match &chair_grids {
            Some(grids) => {
                let index: usize = id
                    .strip_prefix("chair_")
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| format!("bad chair id {id}"))?;
                grids
                    .get(index)
                    .cloned()
                    .ok_or_else(|| format!("no chair {index}"))?
            }
            None => binvox::read_binvox(&data.join(format!("{id}.binvox")))
                .map_err(|e| e.to_string())?,
        };
        let frame = tsdf::voxel_frame(&grid).ok_or_else(|| format!("{id} is empty"))?;
        tsdf::tsdf_from_voxels(&grid, &frame, &params).map_err(|e| e.to_string())
    };
    let ious = (0..val.len())
        .into_par_iter()
        .map(|i| -> Result<[f64; 2], String> {
            let v = tsdf_of(&val.ids()[i])?;
            let coarse = decode(val.coarse(i), None, &cfg).map_err(|e| e.to_string())?;
            let full = decode(val.coarse(i), Some(val.fine(i)), &cfg).map_err(|e| e.to_string())?;
            Ok([
                cns_edit_engine::measure::iou(&v, &coarse),
                cns_edit_engine::measure::iou(&v, &full),
            ])
        })
        .collect::<Result<Vec<_>, String>>()?;
    let n = ious.len().max(1) as f64;
    let mean = |k: usize| ious.iter().map(|r| r[k]).sum::<f64>() / n;
    println!(
        "validation ({} shapes, {:.1} s): occupancy IoU vs the 64^3 TSDF: decode(coarse, None) \
         {:.4}, decode(coarse, fine) {:.4}",
        ious.len(),
        start.elapsed().as_secs_f64(),
        mean(0),
        mean(1)
    );
    Ok(())
}
