//! Candidate familiarity measures, one table (issue 16: a v-prediction model explains an
//! airplane as well as its validation benches by the load's one-pass measures, so the honest
//! limits need one that still tells it apart).
//!
//! For every validation shape of `shapenet-bench` (a bench model's; decoded from the dataset
//! cache, as `cns-edit fit-limits` loads it) and for shapes the model must call unfamiliar
//! (the limits test's torus, airplane and gear) or must not (the shipped demo bench), at the
//! editor's 128^3, each candidate measure: the denoising error at each timestep of
//! [`TIMESTEPS`] alone (eps units, `--seeds` noises each), with the encoder's code and with
//! the prior's mean code, their ratio (how much of the error the shape's own code explains),
//! the DDIM round trip from t (noise the coarse volume to t with a fixed noise, denoise in
//! `--round-steps` calls with the encoder's code: the mean squared distance to where it
//! started), the worst cells of a denoising error, the shape's energy and the load's error
//! over it (the load's [`cns_edit_engine::edit::model_fit::ModelFit::relative_error`]).
//! Prints, per measure, the limit `fit-limits` would write (all but `TAIL` of the validation
//! shapes within it), the median, and each other shape's value over the limit (above 1:
//! called unfamiliar).
//!
//! `cargo run --release -p cns-edit-engine --example familiarity_sweep -- [--model DIR]
//! [--data DIR] [--cache DIR] [--seeds N] [--round-steps N] [--max N]`

mod fit_shapes;

use std::time::Instant;

use cns_edit_engine::candle_core::Tensor;
use cns_edit_engine::diffusion::{SeededRng, randn_like};
use cns_edit_engine::edit::model_fit::{FIT_SEED, FIT_TIMESTEPS, TAIL};
use cns_edit_engine::geometry::primitives;
use cns_edit_engine::model::weights::ShapeModel;
use fit_shapes::{Args, FitShapes, Res, odd_shapes};

/// The timesteps measured one by one.
const TIMESTEPS: [usize; 8] = [25, 75, 150, 250, 400, 600, 800, 950];

/// The starts of the DDIM round trip.
const ROUND_TRIPS: [usize; 2] = [300, 600];

/// The `q` quantile of `values` by nearest rank, as `fit-limits` takes it.
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = (q * (v.len() - 1) as f64).round() as usize;
    v[rank.min(v.len() - 1)]
}

fn mse(a: &Tensor, b: &Tensor) -> Res<f64> {
    Ok(f64::from((a - b)?.sqr()?.mean_all()?.to_scalar::<f32>()?))
}

/// Per-cell measures of a denoising error at the load's six timesteps (one call and one
/// noise of its own each, not the load's batched noise): the mean of the worst 1% and 5% of
/// cells, the worst cell, and the worst 1% over the median cell; then the shape's energy
/// ([`ShapeModel::shape_energy`]).
fn cell_measures(
    model: &ShapeModel,
    schedule: &cns_edit_engine::diffusion::NoiseSchedule,
    x0: &Tensor,
    z0: &Tensor,
) -> Res<Vec<f64>> {
    let dims = x0.dims().to_vec();
    let cells: usize = dims[2..].iter().product();
    let mut map = vec![0f64; cells];
    for (i, &t) in FIT_TIMESTEPS.iter().enumerate() {
        let mut rng = SeededRng::new(FIT_SEED + 100 + i as u64);
        let noise = randn_like(x0, &mut rng)?;
        let x_t = schedule.q_sample(x0, &[t], &noise)?;
        let eps = model.eps(&x_t, t, z0)?;
        let err: Vec<f32> = (eps - noise)?.sqr()?.mean(1)?.flatten_all()?.to_vec1()?;
        for (m, e) in map.iter_mut().zip(err) {
            *m += f64::from(e) / FIT_TIMESTEPS.len() as f64;
        }
    }
    let mut sorted = map.clone();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let top = |share: f64| {
        let k = ((cells as f64 * share).ceil() as usize).max(1);
        sorted[..k].iter().sum::<f64>() / k as f64
    };
    let median = sorted[cells / 2];
    Ok(vec![
        top(0.01),
        top(0.05),
        sorted[0],
        top(0.01) / median.max(1e-12),
        model.shape_energy(x0)?,
    ])
}

fn main() -> Res<()> {
    let args = Args::new();
    let seeds: u64 = args.flag("--seeds").map_or(Ok(2), |v| v.parse())?;
    if seeds == 0 {
        return Err("--seeds must be at least 1".into());
    }
    let round_steps: usize = args.flag("--round-steps").map_or(Ok(5), |v| v.parse())?;
    let mut named = odd_shapes();
    named.push(("demo bench", primitives::demo_bench()));
    let names: Vec<&str> = named.iter().map(|(n, _)| *n).collect();
    let FitShapes {
        device,
        model,
        prior,
        count,
        shapes,
    } = FitShapes::load(&args, named)?;
    let schedule = model.schedule()?;
    let rep = model.config.representation.clone();

    let mean_code = Tensor::from_vec(prior.mean.clone(), (1, prior.dim()), &device)?;
    let mut labels: Vec<String> = vec!["load's error (6 t, 1 noise)".into()];
    for t in TIMESTEPS {
        labels.push(format!("error at t = {t}, own code"));
        labels.push(format!("error at t = {t}, mean code"));
        labels.push(format!("error at t = {t}, own / mean"));
    }
    for t in ROUND_TRIPS {
        labels.push(format!("round trip from t = {t}"));
    }
    labels.extend(
        [
            "top 1% cells error (6 t)",
            "top 5% cells error (6 t)",
            "max cell error (6 t)",
            "top 1% / median cell",
            "shape energy",
            "load's error / shape energy",
            "error at t = 600 / shape energy",
            "error at t = 950 / shape energy",
        ]
        .map(String::from),
    );
    let start = Instant::now();
    let mut rows: Vec<(Option<&str>, Vec<f64>)> = Vec::new();
    for (name, volume) in &shapes {
        let x0 = model.coarse_of(&volume.resampled(rep.resolution), &device)?;
        let z0 = model.encode(&x0)?;
        let mut row = vec![model.denoising_error(&x0, &z0, &FIT_TIMESTEPS, FIT_SEED)?];
        for t in TIMESTEPS {
            let (mut own, mut mean) = (0.0, 0.0);
            for s in 0..seeds {
                own += model.denoising_error(&x0, &z0, &[t], FIT_SEED + s)?;
                mean += model.denoising_error(&x0, &mean_code, &[t], FIT_SEED + s)?;
            }
            row.extend([own / seeds as f64, mean / seeds as f64, own / mean]);
        }
        for t in ROUND_TRIPS {
            let mut rng = SeededRng::new(FIT_SEED);
            let noise = randn_like(&x0, &mut rng)?;
            let x_t = schedule.q_sample(&x0, &[t], &noise)?;
            let back = model.denoise(&x_t, t, &z0, round_steps)?;
            row.push(mse(&back, &x0)?);
        }
        row.extend(cell_measures(&model, &schedule, &x0, &z0)?);
        let energy = row[row.len() - 1];
        let (own600, own950) = (row[1 + 3 * 5], row[1 + 3 * 7]);
        row.extend([row[0] / energy, own600 / energy, own950 / energy]);
        rows.push((*name, row));
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / shapes.len() as f64;

    println!(
        "{count} validation shapes; limit: the {:.1}% quantile of theirs; others as value / limit\n",
        100.0 * (1.0 - TAIL)
    );
    print!("| measure | limit | median |");
    for n in &names {
        print!(" {n} |");
    }
    println!();
    println!("|{}", " --- |".repeat(3 + names.len()));
    for (m, label) in labels.iter().enumerate() {
        let valid: Vec<f64> = rows
            .iter()
            .filter(|r| r.0.is_none())
            .map(|r| r.1[m])
            .collect();
        let limit = quantile(&valid, 1.0 - TAIL);
        print!("| {label} | {limit:.4} | {:.4} |", quantile(&valid, 0.5));
        for n in &names {
            let value = rows
                .iter()
                .find(|r| r.0 == Some(*n))
                .map_or(f64::NAN, |r| r.1[m]);
            print!(" {:.3} |", value / limit);
        }
        println!();
    }
    println!("\n{ms:.0} ms per shape for all measures");
    Ok(())
}
