//! How the z refinement's settings move the honest limits' code distance (issue 15: the
//! refinement is most of the load, and only the familiarity check needs it).
//!
//! For each setting `STEPS:LR` (Adam steps on z and their learning rate; batch and seed as the
//! edit engine's load), the code distance under the prior of every validation shape's refined
//! code (the shape decoded from the dataset cache, as `cns-edit fit-limits` loads it) and of
//! the shapes the model must call unfamiliar (a torus, an airplane, a gear: the limits test's
//! meshes, at the editor's 128^3). Prints, per setting, the limit `fit-limits` would write (all
//! but `TAIL` of the validation codes within it), the median, each odd shape's distance over
//! the limit (above 1: called unfamiliar by its code), and the time per refinement step.
//! Then the same for measures of one backward instead of the refinement: the gradient of the
//! denoising error (the load's own, at the encoder's code) with respect to the code, its norm
//! plain and in the prior's whitened units (`|L^T g|`), and the code distance of one
//! sign step `z0 - a sign(g)` (what Adam's first steps move) for `a` = 0.25 and 0.5.
//!
//! `cargo run --release -p cns-edit-engine --example fit_sweep -- [--model DIR] [--data DIR]
//! [--cache DIR] [--settings 0:0,10:0.05,4:0.125] [--max N]`

mod fit_shapes;

use std::time::Instant;

use cns_edit_engine::edit::EditConfig;
use cns_edit_engine::edit::model_fit::{FIT_SEED, FIT_TIMESTEPS, TAIL};
use fit_shapes::{Args, FitShapes, Res, odd_shapes};

fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

fn main() -> Res<()> {
    let args = Args::new();
    let settings: Vec<(usize, f64)> = args
        .flag("--settings")
        .unwrap_or_else(|| "0:0,10:0.05,5:0.1,4:0.125,3:0.167,2:0.25".into())
        .split(',')
        .map(|s| {
            let (k, lr) = s.split_once(':').ok_or("settings are STEPS:LR")?;
            Ok((k.parse()?, lr.parse()?))
        })
        .collect::<Res<_>>()?;
    let FitShapes {
        device,
        model,
        prior,
        count,
        shapes,
    } = FitShapes::load(&args, odd_shapes())?;
    let rep = model.config.representation.clone();
    // The load's own refinement, with each setting's steps and learning rate.
    let refine = |refine_steps: usize, refine_lr: f64| {
        EditConfig {
            refine_steps,
            refine_lr,
            ..EditConfig::default()
        }
        .refine_config()
    };

    // Each shape's x0 and encoder code once; every setting refines from them.
    let coded = shapes
        .iter()
        .map(|(name, volume)| {
            let x0 = model.coarse_of(&volume.resampled(rep.resolution), &device)?;
            let z0 = model.encode(&x0)?;
            Ok((*name, x0, z0))
        })
        .collect::<Res<Vec<_>>>()?;

    println!(
        "{count} validation shapes; limit: the {:.1}% quantile of their code distances\n",
        100.0 * (1.0 - TAIL)
    );
    println!(
        "| steps | lr | limit | median | torus / limit | airplane / limit | gear / limit | ms per step |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for &(steps, lr) in &settings {
        let config = refine(steps, lr);
        let start = Instant::now();
        let mut valid = Vec::new();
        let mut odd = Vec::new();
        for (name, x0, z0) in &coded {
            let z = model.refine_code(x0, z0, &config, |_, _| Ok(()))?;
            let d = prior
                .code_distance(&z.flatten_all()?.to_vec1::<f32>()?)
                .ok_or("the code does not fit the prior")?;
            match name {
                None => valid.push(d),
                Some(n) => odd.push((*n, d)),
            }
        }
        let secs = start.elapsed().as_secs_f64();
        let limit = quantile(&valid, 1.0 - TAIL);
        let ratio = |n: &str| {
            odd.iter()
                .find(|(name, _)| *name == n)
                .map_or(f64::NAN, |(_, d)| d / limit)
        };
        let per_step = if steps == 0 {
            0.0
        } else {
            secs * 1e3 / (steps * coded.len()) as f64
        };
        println!(
            "| {steps} | {lr} | {limit:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {per_step:.0} |",
            quantile(&valid, 0.5),
            ratio("torus"),
            ratio("airplane"),
            ratio("gear"),
        );
    }

    // One backward: the gradient of the denoising error at the encoder's code.
    let start = Instant::now();
    let mut rows: Vec<(Option<&str>, [f64; 4])> = Vec::new();
    for (name, x0, z0) in &coded {
        // The load's own measurement.
        let (_, g) = model.denoising_error_and_gradient(x0, z0, &FIT_TIMESTEPS, FIT_SEED)?;
        let z0v: Vec<f32> = z0.flatten_all()?.to_vec1()?;
        let plain = g.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
        let whitened = prior
            .whitened_norm(&g)
            .ok_or("the gradient does not fit the prior")?;
        let sign_step = |a: f32| {
            let z: Vec<f32> = z0v
                .iter()
                .zip(&g)
                .map(|(z, g)| z - a * g.signum())
                .collect();
            prior.code_distance(&z).unwrap_or(f64::NAN)
        };
        rows.push((*name, [plain, whitened, sign_step(0.25), sign_step(0.5)]));
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / coded.len() as f64;
    println!(
        "\n| gradient measure | limit | median | torus / limit | airplane / limit | gear / limit |"
    );
    println!("| --- | --- | --- | --- | --- | --- |");
    let labels = [
        "|g|",
        "|L^T g|",
        "distance of z0 - 0.25 sign(g)",
        "distance of z0 - 0.5 sign(g)",
    ];
    for (m, label) in labels.iter().enumerate() {
        let valid: Vec<f64> = rows
            .iter()
            .filter(|r| r.0.is_none())
            .map(|r| r.1[m])
            .collect();
        let limit = quantile(&valid, 1.0 - TAIL);
        let ratio = |n: &str| {
            rows.iter()
                .find(|r| r.0 == Some(n))
                .map_or(f64::NAN, |r| r.1[m] / limit)
        };
        println!(
            "| {label} | {limit:.4} | {:.4} | {:.3} | {:.3} | {:.3} |",
            quantile(&valid, 0.5),
            ratio("torus"),
            ratio("airplane"),
            ratio("gear")
        );
    }
    println!("\n{ms:.0} ms per shape for the forward + backward");
    Ok(())
}
