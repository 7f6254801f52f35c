//! The shape model's passes at batch 1 against the machine's own matmul rate (issue 3 item 5):
//! one U-Net forward, one `features` pass + backward to z (an edit step), the encoder, the
//! detail decoder and one DDIM decode from t = 200, each with time, FLOPs and GFLOP/s.
//! With the shipped model also the editor's load of the demo bench at 128^3 (encode, the
//! denoising-error check, refinement, inversion, decode) and the decode of its latent.
//!
//! Then, with the shipped bench model (`assets/models/bench`, or `--model DIR`), where the time
//! of the two steps that matter goes (issue 15): a training step at batch 8 (encoder + U-Net +
//! detail decoder, backward, AdamW; synthetic batches) and the editor's edit step (a delete on
//! the demo bench through `EditEngine`, the default variables, previews off), each as time per
//! step, GFLOP/s against the matmul rate, and a breakdown by kind of op ([`profile`]: the
//! engine's kernels time themselves; "other" is what the step's wall time leaves: element-wise
//! ops, SiLU, matmuls, copies, the optimiser). The PyTorch twin's same two steps
//! (`tools/gpu/profile_step.py`, same threads) are printed beside them when `python3` with
//! torch is there. Peak memory (`VmHWM`) of the training steps and of the engine after
//! loading a shape is printed too.
//!
//! `cargo bench -p cns-edit-engine --bench model` (a plain `main`; `-- --steps N` sets the
//! DDIM decode's steps, default 10; `--model DIR`; `--no-twin` skips the PyTorch run;
//! `--only train|edit` runs that step's profile alone, for `perf record`).
//! The first table's weights are random (seeded): speed does not depend on them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Module, Result, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use cns_edit_engine::diffusion::{NoiseSchedule, SeededRng, randn};
use cns_edit_engine::edit::{EditConfig, EditEngine};
use cns_edit_engine::geometry::{Volume, primitives, tsdf};
use cns_edit_engine::model::flops;
use cns_edit_engine::model::weights::{ModelConfig, ShapeModel};
use cns_edit_engine::nn::profile::{self, OpKind};
use cns_edit_engine::ops::{Operation, Region};
use cns_edit_engine::train::{TrainBatch, TrainConfig, Trainer, TrainingSet};
use glam::Vec3;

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
    cns_edit_engine::allocator::tune();
    cns_edit_engine::threads::configure();
    // On a rayon worker, as the editor's engine thread runs its jobs and the CLI its command.
    cns_edit_engine::threads::on_pool(run)
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args
        .iter()
        .position(|a| a == "--steps")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model_dir = args
        .iter()
        .position(|a| a == "--model")
        .and_then(|i| args.get(i + 1))
        .map_or_else(|| root.join("assets/models/bench"), PathBuf::from);
    let only = args
        .iter()
        .position(|a| a == "--only")
        .and_then(|i| args.get(i + 1));
    if let Some(only) = only {
        let p = match only.as_str() {
            "train" => train_profile(&model_dir, 8, 10)?,
            "edit" => edit_profile(&model_dir)?,
            other => {
                return Err(candle_core::Error::Msg(format!(
                    "--only {other}: expected train or edit"
                )));
            }
        };
        print_breakdown(only, &p, None);
        print_load(&p);
        println!(
            "peak memory (VmHWM) of the {only} profile: {:.0} MiB",
            p.peak_mib
        );
        return Ok(());
    }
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

    if !model_dir.join("config.json").is_file() {
        println!(
            "no model in {}: the step profiles are skipped",
            model_dir.display()
        );
        return Ok(());
    }
    let threads = rayon::current_num_threads();
    println!();
    println!(
        "step profiles, model {} ({threads} threads)",
        model_dir.display()
    );
    let train = train_profile(&model_dir, 8, 3)?;
    // The trainer's freed heap stays mapped (`allocator::tune`): hand it back, so the edit's
    // peak is the engine's own and not the training profile's leftovers.
    cns_edit_engine::allocator::release();
    let edit = edit_profile(&model_dir)?;
    let train_flops = 3.0 * 8.0 * model_flops(&train.config);
    let edit_flops = 3.0
        * flops::unet_flops(&edit.config.unet, coarse_size(&edit.config))
            .features(edit.config.unet.feature_block);
    for (name, p, f) in [
        ("training step (batch 8)", &train, train_flops),
        ("edit step (shipped model)", &edit, edit_flops),
    ] {
        let achieved = f / p.secs / 1e9;
        println!(
            "{name:<30} {:>10.1} ms {:>8.2} GFLOP {:>8.1} GFLOP/s {:>6.2} of matmul",
            p.secs * 1e3,
            f / 1e9,
            achieved,
            achieved / rate
        );
    }
    print_load(&edit);
    let twin = if args.iter().any(|a| a == "--no-twin") {
        None
    } else {
        twin_profile(&root, &model_dir, threads)
    };
    print_breakdown(
        "training step (batch 8)",
        &train,
        twin.as_ref().map(|t| (t.0, &t.2)),
    );
    print_breakdown(
        "edit step (shipped model)",
        &edit,
        twin.as_ref().map(|t| (t.1, &t.3)),
    );
    println!(
        "peak memory (VmHWM): training at batch 8 {:.0} MiB; the engine after loading the demo \
         bench at 128^3 {:.0} MiB",
        train.peak_mib, edit.peak_mib
    );
    Ok(())
}

/// FLOPs of one forward of the encoder, the U-Net and the detail decoder on one shape.
fn model_flops(cfg: &ModelConfig) -> f64 {
    let n = coarse_size(cfg);
    flops::unet_flops(&cfg.unet, n).total()
        + flops::encoder_flops(&cfg.encoder, n)
        + flops::detail_flops(&cfg.detail, 2 * n)
}

/// The coarse grid's size of a model (its resolution halved per wavelet level).
fn coarse_size(cfg: &ModelConfig) -> usize {
    cfg.representation.resolution >> cfg.representation.levels
}

/// A profiled step: seconds per step, seconds per kind of op per step, the model's config and
/// the peak resident memory (MiB) around it.
struct StepProfile {
    secs: f64,
    kinds: Vec<(OpKind, f64)>,
    config: ModelConfig,
    peak_mib: f64,
    /// For the edit: the engine's load of the shape and its decode of the loaded latent.
    load: Option<LoadTimes>,
}

/// What the editor waits for around the edit steps (issue 15's load and decode targets).
struct LoadTimes {
    /// Encode + refine + the denoising-error check + inversion + decode, seconds.
    load: f64,
    /// The steps of the load (model calls and fit steps), for the label.
    load_calls: usize,
    /// The load's stages, seconds: before the first model call (TSDF resampling, encode, the
    /// denoising-error check), refinement, coarse fit, inversion with its correction rounds,
    /// decode (with the detail decoder).
    stages: [f64; 5],
    /// The DDIM decode of the loaded latent from its t + the detail decoder, seconds.
    decode: f64,
    /// Its U-Net calls, and the t it starts from.
    decode_calls: usize,
    t: usize,
    /// The decode's kernels by kind (seconds per decode, one profiled decode after the timed
    /// ones).
    decode_kinds: Vec<(OpKind, f64)>,
    /// The coarse fit alone (one profiled fit of the shape's x0 against its 128^3 TSDF):
    /// seconds, and its kernels by kind.
    fit: f64,
    fit_kinds: Vec<(OpKind, f64)>,
}

/// The kinds' seconds per step since the counters' last reset, over `steps` steps.
fn kinds_per(steps: usize) -> Vec<(OpKind, f64)> {
    profile::snapshot()
        .into_iter()
        .map(|(k, t, _)| (k, t.as_secs_f64() / steps as f64))
        .collect()
}

/// Clears the kernel's peak-RSS mark (`/proc/self/clear_refs`), where the kernel allows it.
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The peak resident memory since the last [`reset_peak`], MiB (`VmHWM`; NaN off Linux).
fn peak_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kib| kib / 1024.0)
}

/// Random batches of the model's shapes (speed does not depend on the data).
struct Synthetic {
    c: usize,
    n: usize,
}

impl TrainingSet for Synthetic {
    fn len(&self) -> usize {
        64
    }

    fn batch(&self, indices: &[usize], device: &Device) -> cns_edit_engine::Result<TrainBatch> {
        let err = |e| cns_edit_engine::Error::from_candle("synthetic batch", e);
        let (b, n) = (indices.len(), self.n);
        let coarse = Tensor::randn(0f32, 1.0, (b, self.c, n, n, n), device).map_err(err)?;
        let input = Tensor::randn(0f32, 1.0, (b, 1, 2 * n, 2 * n, 2 * n), device).map_err(err)?;
        let target = Tensor::randn(0f32, 0.1, (b, 7, 2 * n, 2 * n, 2 * n), device).map_err(err)?;
        Ok(TrainBatch {
            coarse,
            detail: Some((input, target)),
        })
    }
}

/// `steps` training steps at batch `batch` from the shipped weights (after one warm-up).
fn train_profile(model_dir: &Path, batch: usize, steps: usize) -> Result<StepProfile> {
    let wrap = candle_core::Error::wrap;
    let config = TrainConfig {
        batch_size: batch,
        ..TrainConfig::default()
    };
    let mut trainer = Trainer::from_model(model_dir, config, &Device::Cpu).map_err(wrap)?;
    let cfg = trainer.model().config.clone();
    let data = Synthetic {
        c: cfg.unet.in_channels,
        n: coarse_size(&cfg),
    };
    trainer.train_step(&data).map_err(wrap)?;
    reset_peak();
    profile::reset();
    profile::enable(true);
    let start = Instant::now();
    for _ in 0..steps {
        trainer.train_step(&data).map_err(wrap)?;
    }
    let secs = start.elapsed().as_secs_f64() / steps as f64;
    profile::enable(false);
    Ok(StepProfile {
        secs,
        kinds: kinds_per(steps),
        config: cfg,
        peak_mib: peak_mib(),
        load: None,
    })
}

/// The editor's optimisation step: a delete of the demo bench's left end (the edit
/// benchmark's case) at the default settings, previews off, timed from its first step's
/// report to its last (the proposal before and the final decode after are left out).
fn edit_profile(model_dir: &Path) -> Result<StepProfile> {
    let wrap = candle_core::Error::wrap;
    let model = ShapeModel::load(model_dir, &Device::Cpu).map_err(wrap)?;
    let cfg = model.config.clone();
    let config = EditConfig {
        preview_every: 0,
        ..EditConfig::default()
    };
    let volume = tsdf::tsdf_from_mesh(
        &primitives::demo_bench(),
        &tsdf::TsdfParams {
            truncation: cfg.representation.truncation,
            ..tsdf::TsdfParams::with_resolution(128)
        },
    )
    .map_err(wrap)?;
    let config_steps = (
        config.refine_steps,
        config.coarse_fit.steps,
        config.inversion_steps,
        config.inversion_rounds,
        config.decode_steps,
    );
    let engine = EditEngine::new(model, config).map_err(wrap)?;
    reset_peak();
    // Load twice, timing the second (the first pays for one-off allocations and page faults).
    engine
        .from_volume(&volume, &mut |_, _| Ok(()))
        .map_err(wrap)?;
    let start = Instant::now();
    let mut ticks = Vec::new();
    let shape = engine
        .from_volume(&volume, &mut |_, _| {
            ticks.push(start.elapsed().as_secs_f64());
            Ok(())
        })
        .map_err(wrap)?;
    let load = start.elapsed().as_secs_f64();
    // Each tick comes before its step: the refinement's first, the coarse fit's, the
    // inversion's, each correction round's (a decode and an inversion), the final decode's.
    let (refine, fit, invert, rounds, decode_steps) = config_steps;
    let at = |i: usize| ticks.get(i).copied().unwrap_or(load);
    let x_t_end = refine + fit + invert + rounds * (decode_steps + invert);
    let stages = [
        at(0),
        at(refine) - at(0),
        at(refine + fit) - at(refine),
        at(x_t_end) - at(refine + fit),
        load - at(x_t_end),
    ];
    let loaded_mib = peak_mib();
    let mut decode_calls = 0;
    let decode = best_of(2, || {
        decode_calls = 0;
        engine
            .from_latent_with(&shape.latent, None, &mut |_, _| {
                decode_calls += 1;
                Ok(())
            })
            .map(|_| ())
            .map_err(wrap)
    })?;
    profile::reset();
    profile::enable(true);
    let profiled = engine
        .from_latent_with(&shape.latent, None, &mut |_, _| Ok(()))
        .map(|_| ())
        .map_err(wrap);
    profile::enable(false);
    profiled?;
    let decode_kinds = kinds_per(1);
    let x0 = model_x0(&engine, &volume).map_err(wrap)?;
    profile::reset();
    profile::enable(true);
    let fit_start = Instant::now();
    let fitted =
        engine
            .model()
            .fit_coarse(&x0, &volume, &engine.config().coarse_fit, |_, _| Ok(()));
    let fit = fit_start.elapsed().as_secs_f64();
    profile::enable(false);
    fitted.map_err(wrap)?;
    let fit_kinds = kinds_per(1);
    let load = Some(LoadTimes {
        load,
        load_calls: engine.load_steps(),
        stages,
        decode,
        decode_calls,
        t: shape.latent.t,
        decode_kinds,
        fit,
        fit_kinds,
    });
    let op = Operation::Delete {
        region: Region::Box {
            min: Vec3::new(-1.0, -0.6, -0.4),
            max: Vec3::new(-0.6, 0.6, 0.4),
        },
    };
    let mut first: Option<Instant> = None;
    let mut last = (Duration::ZERO, 0usize, Vec::new());
    profile::reset();
    engine
        .apply_detailed(&shape, &[op], None, &mut |p| {
            if p.step == 1 {
                profile::reset();
                profile::enable(true);
                first = Some(Instant::now());
            } else if let Some(start) = first {
                last = (start.elapsed(), p.step - 1, profile::snapshot());
            }
            Ok(())
        })
        .map_err(wrap)?;
    profile::enable(false);
    let (elapsed, steps, kinds) = last;
    if steps == 0 {
        return Err(candle_core::Error::Msg(
            "the edit stopped after one step".into(),
        ));
    }
    Ok(StepProfile {
        secs: elapsed.as_secs_f64() / steps as f64,
        kinds: kinds
            .into_iter()
            .map(|(k, t, _)| (k, t.as_secs_f64() / steps as f64))
            .collect(),
        config: cfg,
        peak_mib: loaded_mib,
        load,
    })
}

/// The true coarse volume x0 of `volume` under `engine`'s model (where the load's fit starts).
fn model_x0(engine: &EditEngine, volume: &Volume) -> cns_edit_engine::Result<Tensor> {
    let model = engine.model();
    let n = model.config.representation.resolution;
    model.coarse_of(&volume.resampled(n), &Device::Cpu)
}

/// "kind ms, kind ms; other ms" for the kernels' seconds by kind within `total` seconds (the
/// kinds that ran, then the time outside every timed kernel).
fn kernel_summary(kinds: &[(OpKind, f64)], total: f64) -> String {
    let timed: f64 = kinds.iter().map(|(_, s)| s).sum();
    let ran: Vec<String> = kinds
        .iter()
        .filter(|(_, s)| *s > 0.0)
        .map(|(k, s)| format!("{} {:.0}", k.label(), s * 1e3))
        .collect();
    format!(
        "{}; other {:.0}",
        ran.join(", "),
        (total - timed).max(0.0) * 1e3
    )
}

/// The edit profile's load and decode rows (nothing for a training profile).
fn print_load(p: &StepProfile) {
    if let Some(l) = &p.load {
        println!(
            "{:<30} {:>10.1} ms ({} U-Net calls + detail decoder)",
            format!("decode from t={} (shipped)", l.t),
            l.decode * 1e3,
            l.decode_calls
        );
        println!(
            "  decode kernels (ms, one profiled decode): {}",
            kernel_summary(&l.decode_kinds, l.decode)
        );
        println!(
            "{:<30} {:>10.1} ms (encode, denoising error, {} refine/fit/inversion/decode steps)",
            "load at 128^3 (shipped)",
            l.load * 1e3,
            l.load_calls
        );
        let [setup, refine, fit, invert, decode] = l.stages.map(|s| s * 1e3);
        println!(
            "  load stages: resample + encode + denoising error {setup:.0} ms, refinement \
             {refine:.0} ms, coarse fit {fit:.0} ms, inversion + correction {invert:.0} ms, \
             decode + detail {decode:.0} ms"
        );
        println!(
            "  coarse fit alone {:.0} ms, kernels (ms): {}",
            l.fit * 1e3,
            kernel_summary(&l.fit_kinds, l.fit)
        );
    }
}

/// The twin's (train step s, edit step s, train kinds, edit kinds), or `None` (printed why).
#[allow(clippy::type_complexity)]
fn twin_profile(
    root: &Path,
    model_dir: &Path,
    threads: usize,
) -> Option<(f64, f64, Vec<(String, f64)>, Vec<(String, f64)>)> {
    let out = std::process::Command::new("python3")
        .arg(root.join("tools/gpu/profile_step.py"))
        .arg("--model")
        .arg(model_dir)
        .args([
            "--threads",
            &threads.to_string(),
            "--batch",
            "8",
            "--steps",
            "3",
        ])
        .output();
    let out = match out {
        Ok(out) if out.status.success() => out,
        Ok(out) => {
            println!(
                "PyTorch twin: skipped ({})",
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("failed")
            );
            return None;
        }
        Err(e) => {
            println!("PyTorch twin: skipped (python3: {e})");
            return None;
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let json: serde_json::Value = text
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())?;
    let kinds = |key: &str| -> Vec<(String, f64)> {
        json[key]
            .as_object()
            .map(|m| {
                m.iter()
                    .map(|(k, v)| (k.clone(), v.as_f64().unwrap_or(f64::NAN)))
                    .collect()
            })
            .unwrap_or_default()
    };
    println!(
        "PyTorch twin (torch {}, {threads} threads): training step (batch 8) {:.1} ms, edit step {:.1} ms",
        json["torch"].as_str().unwrap_or("?"),
        json["train_step_s"].as_f64()? * 1e3,
        json["edit_step_s"].as_f64()? * 1e3
    );
    Some((
        json["train_step_s"].as_f64()?,
        json["edit_step_s"].as_f64()?,
        kinds("train_kinds"),
        kinds("edit_kinds"),
    ))
}

/// One step's time by kind of op (ms per step and share), ours and the twin's.
fn print_breakdown(name: &str, ours: &StepProfile, twin: Option<(f64, &Vec<(String, f64)>)>) {
    println!();
    println!("{name}: {:.1} ms per step", ours.secs * 1e3);
    println!("{:<32} {:>10} {:>7}", "kind (cns-edit)", "ms/step", "share");
    let mut timed = 0.0;
    for (kind, secs) in &ours.kinds {
        timed += secs;
        println!(
            "{:<32} {:>10.1} {:>6.1}%",
            kind.label(),
            secs * 1e3,
            100.0 * secs / ours.secs
        );
    }
    let other = (ours.secs - timed).max(0.0);
    println!(
        "{:<32} {:>10.1} {:>6.1}%",
        "other (candle: element-wise, cat, copies, optimiser)",
        other * 1e3,
        100.0 * other / ours.secs
    );
    if let Some((secs, kinds)) = twin {
        println!(
            "{:<32} {:>10} {:>7}",
            "kind (PyTorch twin)", "ms/step", "share"
        );
        let mut kinds = kinds.clone();
        kinds.sort_by(|a, b| b.1.total_cmp(&a.1));
        for (kind, s) in kinds {
            println!("{kind:<32} {:>10.1} {:>6.1}%", s * 1e3, 100.0 * s / secs);
        }
        println!(
            "the twin's step: {:.1} ms; cns-edit / twin = {:.2}",
            secs * 1e3,
            ours.secs / secs
        );
    }
}
