//! Where the chain from pure noise loses the shape: for the first validation shapes, with
//! each shape's own code z, the one-step clean estimate (and, on the approximation channel,
//! the same with the mean code instead) and the DDIM decode from several noise levels t (the
//! shape noised to t first), and DDIM from pure noise with several
//! sampler settings (steps, eta, the clean estimate clamped to the data's range); for a model
//! with a sketch, the sketch itself (its error and decode) and the chain from it noised to
//! several start timesteps.
//! `cargo run --release -p cns-edit --example sampler_probe -- assets/models/bench 24 ../shared/data`
use anyhow::Result;
use cns_edit_app::cli::dataset::ValidationArgs;
use cns_edit_engine::candle_core::{Device, Tensor};
use cns_edit_engine::data::representation;
use cns_edit_engine::diffusion::{SeededRng, randn, randn_like, respaced_timesteps};
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::geometry::components::count_components;
use cns_edit_engine::measure::{self, SURFACE_TOLERANCE};

/// Mean IoU against the truth and mean solid components of a set of decodes.
#[derive(Default)]
struct Tally {
    iou: f64,
    components: f64,
    /// Squared error of the normalised clean estimate: all channels, the first (approximation).
    mse: f64,
    mse_first: f64,
}

impl Tally {
    fn add(&mut self, truth: &Volume, decoded: &Volume) {
        self.iou += measure::iou(truth, decoded);
        self.components += count_components(decoded, -SURFACE_TOLERANCE) as f64;
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let count: usize = args.get(2).map_or(Ok(24), |s| s.parse())?;
    let v = ValidationArgs {
        model: args.get(1).map(Into::into),
        data: args.get(3).map_or("../shared/data", String::as_str).into(),
        cache: None,
        limit: Some(count),
        max_shapes: None,
    }
    .load()?;
    let model = &v.model;
    let split = v.dataset.validation();
    let schedule = model.schedule()?;
    let last_t = model.config.schedule.num_train_timesteps - 1;
    let dev = Device::Cpu;
    let x0s: Vec<Tensor> = (0..v.count)
        .map(|i| model.x0_from_raw(split.coarse(i), &dev))
        .collect::<Result<_, _>>()?;

    // The range of the normalised coarse volumes, per channel, over the shapes probed.
    let all = Tensor::cat(&x0s, 0)?;
    let c = all.dim(1)?;
    let per_channel = all.transpose(0, 1)?.contiguous()?.reshape((c, ()))?;
    let lo = per_channel.min(1)?.reshape((1, c, 1, 1, 1))?;
    let hi = per_channel.max(1)?.reshape((1, c, 1, 1, 1))?;

    // The mean of the probed shapes' codes: what the U-Net gives when the code says nothing
    // about this shape in particular.
    let codes: Vec<Tensor> = x0s
        .iter()
        .map(|x0| model.encode(x0))
        .collect::<Result<_, _>>()?;
    let mean_code = Tensor::cat(&codes, 0)?.mean_keepdim(0)?;
    let levels = [last_t, 900, 800, 700, 600, 400, 200];
    let mut mean_code_mse = vec![0.0; levels.len()];
    let mut one_step: Vec<Tally> = levels.iter().map(|_| Tally::default()).collect();
    let mut from_level: Vec<Tally> = levels.iter().map(|_| Tally::default()).collect();
    let variants = [(25usize, 0.0f64), (25, 1.0), (100, 1.0), (100, 0.5)];
    let mut sampled: Vec<Tally> = variants.iter().map(|_| Tally::default()).collect();
    let mut clamped = Tally::default();
    let sketch_starts = [0usize, 200, 300, 400, 500, 600, 800];
    let mut from_sketch: Vec<Tally> = sketch_starts.iter().map(|_| Tally::default()).collect();
    let mut truth_components = 0.0;
    for (i, x0) in x0s.iter().enumerate() {
        let rep = &model.config.representation;
        let truth = representation::decode(split.coarse(i), Some(split.fine(i)), rep)?;
        truth_components += count_components(&truth, -SURFACE_TOLERANCE) as f64;
        let z = codes[i].clone();
        let noise = randn_like(x0, &mut SeededRng::new(i as u64))?;
        for (k, &t) in levels.iter().enumerate() {
            let x_t = schedule.q_sample(x0, &[t], &noise)?;
            let eps = model.eps(&x_t, t, &z)?;
            let x0_hat = schedule.x0_from_eps(&x_t, &[t], &eps)?;
            one_step[k].add(&truth, &model.decode(&x0_hat)?);
            let err = (&x0_hat - x0)?.sqr()?;
            one_step[k].mse += f64::from(err.mean_all()?.to_scalar::<f32>()?);
            one_step[k].mse_first +=
                f64::from(err.narrow(1, 0, 1)?.mean_all()?.to_scalar::<f32>()?);
            let eps = model.eps(&x_t, t, &mean_code)?;
            let x0_mean = schedule.x0_from_eps(&x_t, &[t], &eps)?;
            let err = (&x0_mean - x0)?.sqr()?.narrow(1, 0, 1)?.mean_all()?;
            mean_code_mse[k] += f64::from(err.to_scalar::<f32>()?);
            // As many steps per unit of t as the sampler's 25 from pure noise.
            let steps = (25 * t).div_ceil(last_t).max(1);
            from_level[k].add(&truth, &model.decode(&model.denoise(&x_t, t, &z, steps)?)?);
        }
        // From pure noise, the noise of `generate` with seed 0.
        for (k, &(steps, eta)) in variants.iter().enumerate() {
            let mut rng = SeededRng::new(0);
            let x_t = randn(&mut rng, x0.dims(), x0.dtype(), &dev)?;
            let out = schedule.ddim_sample(
                |x, t| model.eps(x, t, &z),
                &x_t,
                last_t,
                steps,
                eta,
                &mut rng,
            )?;
            sampled[k].add(&truth, &model.decode(&out)?);
        }
        let mut rng = SeededRng::new(0);
        let mut x = randn(&mut rng, x0.dims(), x0.dtype(), &dev)?;
        let timesteps = respaced_timesteps(last_t + 1, 25, last_t)?;
        for (j, &t) in timesteps.iter().enumerate() {
            let eps = model.eps(&x, t, &z)?;
            let x0_hat = schedule.x0_from_eps(&x, &[t], &eps)?;
            let x0_hat = x0_hat.broadcast_maximum(&lo)?.broadcast_minimum(&hi)?;
            let eps = schedule.eps_from_x0(&x, &[t], &x0_hat)?;
            x = schedule
                .ddim_step(&x, t, timesteps.get(j + 1).copied(), &eps, 0.0, &mut rng)?
                .sample;
        }
        clamped.add(&truth, &model.decode(&x)?);
        if let Some(sketch) = &model.sketch {
            use cns_edit_engine::candle_core::Module;
            let err = (sketch.forward(&z)? - x0)?.sqr()?;
            from_sketch[0].mse += f64::from(err.mean_all()?.to_scalar::<f32>()?);
            from_sketch[0].mse_first +=
                f64::from(err.narrow(1, 0, 1)?.mean_all()?.to_scalar::<f32>()?);
            for (k, &t) in sketch_starts.iter().enumerate() {
                let out = model.generate_from(&z, 0, 25, 0.0, Some(t))?;
                from_sketch[k].add(&truth, &model.decode(&out)?);
            }
        }
    }
    let n = v.count as f64;
    println!(
        "{} validation shapes, solid components {:.2} on average",
        v.count,
        truth_components / n
    );
    println!(
        "{:>5} {:>14} {:>10} {:>10} {:>16} {:>14} {:>11}",
        "t", "one-step IoU", "MSE", "MSE ch 0", "ch 0, mean code", "DDIM IoU", "DDIM comps"
    );
    for (k, t) in levels.iter().enumerate() {
        println!(
            "{t:>5} {:>14.4} {:>10.4} {:>10.4} {:>16.4} {:>14.4} {:>11.2}",
            one_step[k].iou / n,
            one_step[k].mse / n,
            one_step[k].mse_first / n,
            mean_code_mse[k] / n,
            from_level[k].iou / n,
            from_level[k].components / n
        );
    }
    for (k, (steps, eta)) in variants.iter().enumerate() {
        println!(
            "pure noise, {steps} steps, eta {eta}: IoU {:.4}, comps {:.2}",
            sampled[k].iou / n,
            sampled[k].components / n
        );
    }
    println!(
        "pure noise, 25 steps, clean estimate clamped: IoU {:.4}, comps {:.2}",
        clamped.iou / n,
        clamped.components / n
    );
    if model.sketch.is_some() {
        println!(
            "sketch: MSE {:.4}, MSE ch 0 {:.4}",
            from_sketch[0].mse / n,
            from_sketch[0].mse_first / n
        );
        for (k, t) in sketch_starts.iter().enumerate() {
            println!(
                "from the sketch at t = {t}, 25 steps: IoU {:.4}, comps {:.2}",
                from_sketch[k].iou / n,
                from_sketch[k].components / n
            );
        }
    }
    Ok(())
}
