//! Tests of the diffusion module against closed-form values: the schedule, forward noising,
//! DDPM posterior, DDIM steps and inversion, respacing, the loops, timestep sampling, rng.

use candle_core::{DType, Device, Tensor};

use super::*;

type TestResult = Result<(), Box<dyn std::error::Error>>;

const SHAPE: (usize, usize, usize, usize, usize) = (3, 2, 4, 3, 5);

fn host(t: &Tensor) -> Vec<f32> {
    t.flatten_all()
        .and_then(|t| t.to_dtype(DType::F32))
        .and_then(|t| t.to_vec1::<f32>())
        .expect("tensor to host")
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    host(a)
        .iter()
        .zip(host(b))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn max_abs(a: &Tensor) -> f32 {
    host(a).iter().map(|x| x.abs()).fold(0.0, f32::max)
}

/// A batch `(N, C, D, H, W)` of standard normal values.
fn normal_batch(seed: u64) -> Tensor {
    randn(&mut SeededRng::new(seed), SHAPE, DType::F32, &Device::Cpu).expect("randn")
}

/// A smooth "data-like" batch with values in [-1, 1].
fn data_batch(seed: u64) -> Tensor {
    normal_batch(seed).tanh().expect("tanh")
}

fn is_invalid<T: std::fmt::Debug>(r: crate::Result<T>) -> bool {
    matches!(r, Err(crate::Error::Invalid(_)))
}

/// A candle error that wraps [`crate::Error::Invalid`] (its message starts "invalid input").
fn is_candle_invalid<T: std::fmt::Debug>(r: candle_core::Result<T>) -> bool {
    match r {
        Err(e) => e.to_string().contains("invalid input"),
        Ok(_) => false,
    }
}

// ---------------------------------------------------------------------------------------
// Schedule

#[test]
fn linear_betas_and_alphas_cumprod_match_closed_form() -> TestResult {
    let s = NoiseSchedule::new(ScheduleConfig::default())?;
    assert_eq!(s, NoiseSchedule::default());
    assert_eq!(s.num_train_timesteps(), 1000);
    let betas = s.betas();
    assert_eq!(betas[0], 1e-4);
    assert_eq!(betas[999], 0.02);
    // linspace: beta_t = 1e-4 + t (0.02 - 1e-4) / 999.
    for t in [1usize, 199, 500, 998] {
        let expect = 1e-4 + t as f64 * (0.02 - 1e-4) / 999.0;
        assert!((betas[t] - expect).abs() < 1e-17, "beta_{t}");
    }
    // By hand, in f64: abar_t = prod_{i <= t} (1 - beta_i), accumulated here with
    // independently computed betas.
    let by_hand = |t: usize| -> f64 {
        (0..=t)
            .map(|i| 1.0 - (1e-4 + i as f64 * (0.0199 / 999.0)))
            .product()
    };
    // Reference values from numpy (float64):
    //   b = np.linspace(1e-4, 0.02, 1000); a = np.cumprod(1 - b)
    //   a[0] = 0.9999, a[199] = 0.6590385082317941, a[200] = 0.6563470055193468,
    //   a[999] = 4.035829765375676e-05
    let numpy = [
        (0usize, 0.9999f64),
        (199, 0.6590385082317941),
        (200, 0.6563470055193468),
        (999, 4.035829765375676e-05),
    ];
    for (t, reference) in numpy {
        let abar = s.alpha_bar(t)?;
        assert!(
            ((abar - reference) / reference).abs() < 1e-12,
            "abar_{t} = {abar}, numpy {reference}"
        );
        let hand = by_hand(t);
        assert!(((abar - hand) / hand).abs() < 1e-12, "abar_{t} vs by hand");
    }
    assert_eq!(s.alpha_bar_at(None)?, 1.0);
    assert!(s.alphas_cumprod().windows(2).all(|w| w[1] < w[0]));
    Ok(())
}

#[test]
fn schedule_config_validation_and_serde() -> TestResult {
    let bad = [
        ScheduleConfig {
            num_train_timesteps: 0,
            ..Default::default()
        },
        ScheduleConfig {
            beta_start: 0.0,
            ..Default::default()
        },
        ScheduleConfig {
            beta_start: 0.03,
            beta_end: 0.02,
            ..Default::default()
        },
        ScheduleConfig {
            beta_end: 1.0,
            ..Default::default()
        },
        ScheduleConfig {
            beta_end: f64::NAN,
            ..Default::default()
        },
    ];
    for cfg in bad {
        assert!(is_invalid(NoiseSchedule::new(cfg)), "{cfg:?} accepted");
    }
    // T = 1 and a constant schedule are fine.
    let one = NoiseSchedule::new(ScheduleConfig {
        num_train_timesteps: 1,
        beta_start: 0.5,
        beta_end: 0.5,
        ..Default::default()
    })?;
    assert_eq!(one.alphas_cumprod(), &[0.5]);

    let cfg = ScheduleConfig::default();
    let json = serde_json::to_string(&cfg)?;
    assert_eq!(
        json,
        r#"{"num_train_timesteps":1000,"beta_start":0.0001,"beta_end":0.02}"#
    );
    assert_eq!(serde_json::from_str::<ScheduleConfig>(&json)?, cfg);
    // A v-model says so; a config without the field is an eps-model's.
    let v = ScheduleConfig {
        prediction: Prediction::V,
        ..cfg
    };
    let json = serde_json::to_string(&v)?;
    assert!(json.ends_with(r#","prediction":"v"}"#), "{json}");
    assert_eq!(serde_json::from_str::<ScheduleConfig>(&json)?, v);
    assert!(serde_json::from_str::<ScheduleConfig>(&json.replace("\"v\"", "\"x0\"")).is_err());
    Ok(())
}

#[test]
fn v_prediction_round_trips_to_eps_and_x0() -> TestResult {
    let s = NoiseSchedule::new(ScheduleConfig {
        prediction: Prediction::V,
        ..Default::default()
    })?;
    let x0 = normal_batch(11);
    let noise = normal_batch(12);
    for t in [vec![0usize, 500, 999], vec![999]] {
        let x_t = s.q_sample(&x0, &t, &noise)?;
        let v = s.target(&x0, &t, &noise)?;
        // The exact v gives back the exact noise, and through it the exact x0, even at t = 999
        // where an eps-model's x0 multiplies errors by 156.
        assert!(max_abs_diff(&s.eps_from_output(&x_t, &t, &v)?, &noise) < 1e-5);
        let eps = s.eps_from_output(&x_t, &t, &v)?;
        assert!(max_abs_diff(&s.x0_from_eps(&x_t, &t, &eps)?, &x0) < 2e-3);
        // An output error of 0.01 moves x0 by at most 0.01 * sqrt(1 - abar) <= 0.01.
        let off = s.eps_from_output(&x_t, &t, &(v.clone() + 0.01)?)?;
        let x0_off = s.x0_from_eps(&x_t, &t, &off)?;
        let moved = max_abs_diff(&x0_off, &s.x0_from_eps(&x_t, &t, &eps)?);
        assert!(moved < 0.0102 && moved > 0.009, "{moved}");
        // v at a single timestep by hand.
        let a = s.alpha_bar(t[0])?;
        let by_hand = (noise.affine(a.sqrt(), 0.0)? - x0.affine((1.0 - a).sqrt(), 0.0)?)?;
        let first = |x: &Tensor| x.narrow(0, 0, 1);
        assert!(max_abs_diff(&first(&v)?, &first(&by_hand)?) < 1e-6);
    }
    // An eps-model's output is the noise itself, and its target the noise.
    let e = NoiseSchedule::default();
    let x_t = e.q_sample(&x0, &[7], &noise)?;
    assert_eq!(host(&e.eps_from_output(&x_t, &[7], &noise)?), host(&noise));
    assert_eq!(host(&e.target(&x0, &[7], &noise)?), host(&noise));
    assert!(is_candle_invalid(s.target(&x0, &[1000], &noise)));
    assert!(is_candle_invalid(e.eps_from_output(&x_t, &[1000], &noise)));
    Ok(())
}

#[test]
fn out_of_range_timesteps_are_errors_not_panics() -> TestResult {
    let s = NoiseSchedule::default();
    let x = normal_batch(1);
    assert!(is_invalid(s.alpha_bar(1000)));
    assert!(is_invalid(s.posterior(1000)));
    assert!(is_candle_invalid(s.q_sample(&x, &[1000], &x)));
    assert!(is_candle_invalid(s.q_sample(&x, &[0, 1, 1000], &x)));
    assert!(is_candle_invalid(s.x0_from_eps(&x, &[5000], &x)));
    // Wrong number of timesteps, shape mismatch, scalar input.
    assert!(is_candle_invalid(s.q_sample(&x, &[1, 2], &x)));
    assert!(is_candle_invalid(s.q_sample(&x, &[], &x)));
    let other = Tensor::zeros((3, 2, 4, 3, 4), DType::F32, &Device::Cpu)?;
    assert!(is_candle_invalid(s.q_sample(&x, &[1], &other)));
    let scalar = Tensor::new(1f32, &Device::Cpu)?;
    assert!(is_candle_invalid(s.q_sample(&scalar, &[1], &scalar)));
    assert!(is_candle_invalid(s.ddim_step(
        &x,
        1000,
        None,
        &x,
        0.0,
        &mut SeededRng::new(0)
    )));
    assert!(is_candle_invalid(s.ddpm_step(
        &x,
        1000,
        &x,
        &mut SeededRng::new(0)
    )));
    assert!(is_candle_invalid(s.ddim_invert_step(&x, None, 1000, &x)));
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Forward noising and conversions

#[test]
fn q_sample_broadcasts_per_item_timesteps() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(2);
    let noise = normal_batch(3);
    let ts = [0usize, 199, 999];
    let xt = s.q_sample(&x0, &ts, &noise)?;
    assert_eq!(xt.dims(), x0.dims());
    let per_item = SHAPE.1 * SHAPE.2 * SHAPE.3 * SHAPE.4;
    let (hx0, hn, hxt) = (host(&x0), host(&noise), host(&xt));
    for (n, &t) in ts.iter().enumerate() {
        let a = s.alpha_bar(t)?;
        for i in n * per_item..(n + 1) * per_item {
            let expect = a.sqrt() * hx0[i] as f64 + (1.0 - a).sqrt() * hn[i] as f64;
            assert!((hxt[i] as f64 - expect).abs() < 1e-6, "item {n} t {t}");
        }
    }
    // One timestep for the whole batch equals the same timestep repeated.
    let one = s.q_sample(&x0, &[199], &noise)?;
    let rep = s.q_sample(&x0, &[199, 199, 199], &noise)?;
    assert!(max_abs_diff(&one, &rep) < 1e-7);
    // f64 tensors work too, and agree.
    let xt64 = s.q_sample(&x0.to_dtype(DType::F64)?, &ts, &noise.to_dtype(DType::F64)?)?;
    assert_eq!(xt64.dtype(), DType::F64);
    assert!(max_abs_diff(&xt64, &xt) < 1e-6);
    Ok(())
}

#[test]
fn x0_from_eps_inverts_q_sample_and_eps_from_x0_inverts_that() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(4);
    let eps = normal_batch(5);
    for ts in [[0usize, 1, 2], [100, 199, 200], [500, 998, 999]] {
        let xt = s.q_sample(&x0, &ts, &eps)?;
        let x0_back = s.x0_from_eps(&xt, &ts, &eps)?;
        // x0_hat amplifies the f32 rounding of x_t by 1/sqrt(abar) (<= 158 at t = 999).
        let tol = 2e-7 / s.alpha_bar(ts[2])?.sqrt() as f32 * 4.0;
        let err = max_abs_diff(&x0_back, &x0);
        assert!(err < tol, "{ts:?}: x0 error {err} (tol {tol})");
        let eps_back = s.eps_from_x0(&xt, &ts, &x0)?;
        // eps from x0 amplifies by 1/sqrt(1 - abar) (= 100 at t = 0).
        let tol = 2e-7 / (1.0 - s.alpha_bar(ts[0])?).sqrt() as f32 * 4.0;
        let err = max_abs_diff(&eps_back, &eps);
        assert!(err < tol, "{ts:?}: eps error {err} (tol {tol})");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// DDPM

/// Posterior of x_{t-1} given x_t and x0 by Gaussian conditioning, independent of Ho et al.'s
/// formulas: x_{t-1} = sqrt(abar_{t-1}) x0 + sqrt(1 - abar_{t-1}) e1 and
/// x_t = sqrt(alpha_t) x_{t-1} + sqrt(beta_t) e2, so
/// mean = m_prev + cov / var_t (x_t - m_t), var = var_prev - cov^2 / var_t.
fn conditioned_posterior(s: &NoiseSchedule, t: usize, x0: f64, xt: f64) -> (f64, f64) {
    let abar_prev = if t == 0 {
        1.0
    } else {
        s.alphas_cumprod()[t - 1]
    };
    let alpha = 1.0 - s.betas()[t];
    let (m_prev, var_prev) = (abar_prev.sqrt() * x0, 1.0 - abar_prev);
    let (m_t, var_t) = (
        (abar_prev * alpha).sqrt() * x0,
        alpha * var_prev + s.betas()[t],
    );
    let cov = alpha.sqrt() * var_prev;
    (
        m_prev + cov / var_t * (xt - m_t),
        var_prev - cov * cov / var_t,
    )
}

#[test]
fn ddpm_posterior_equals_closed_form() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(6);
    let eps = normal_batch(7);
    for t in [0usize, 1, 10, 199, 200, 750, 999] {
        let p = s.posterior(t)?;
        let xt = s.q_sample(&x0, &[t], &eps)?;
        let (mean, var) = s.posterior_mean_variance(&x0, &xt, t)?;
        assert_eq!(var, p.variance);
        let (hx0, hxt, hmean) = (host(&x0), host(&xt), host(&mean));
        for i in 0..hx0.len() {
            let (m, v) = conditioned_posterior(&s, t, hx0[i] as f64, hxt[i] as f64);
            assert!((hmean[i] as f64 - m).abs() < 2e-6, "t {t}: mean");
            assert!(
                (var - v).abs() < 1e-12 * v.max(1e-12),
                "t {t}: var {var} vs {v}"
            );
        }
        // Ho et al. eq. 11 (eps form of the mean) equals the step's mean (zero noise).
        let step = s.ddpm_step_with_noise(&xt, t, &eps, &xt.zeros_like()?)?;
        let alpha = 1.0 - s.betas()[t];
        let c = s.betas()[t] / (1.0 - s.alpha_bar(t)?).sqrt();
        let eq11 = ((&xt - eps.affine(c, 0.0)?)? * (1.0 / alpha.sqrt()))?;
        let tol = if t == 0 { 3e-5 } else { 2e-6 };
        assert!(max_abs_diff(&step.sample, &eq11) < tol, "t {t}: eq. 11");
        assert!(max_abs_diff(&step.x0_hat, &x0) < 1e-3, "t {t}: x0_hat");
    }
    let p0 = s.posterior(0)?;
    assert_eq!((p0.coef_x0, p0.coef_xt, p0.variance), (1.0, 0.0, 0.0));
    Ok(())
}

#[test]
fn ddpm_step_noise_is_deterministic_and_absent_at_t0() -> TestResult {
    let s = NoiseSchedule::default();
    let x = normal_batch(8);
    let eps = normal_batch(9);
    let a = s.ddpm_step(&x, 300, &eps, &mut SeededRng::new(11))?;
    let b = s.ddpm_step(&x, 300, &eps, &mut SeededRng::new(11))?;
    let c = s.ddpm_step(&x, 300, &eps, &mut SeededRng::new(12))?;
    assert_eq!(host(&a.sample), host(&b.sample));
    assert!(max_abs_diff(&a.sample, &c.sample) > 1e-3);
    // Matches the explicit-noise variant with the same draw.
    let z = randn_like(&x, &mut SeededRng::new(11))?;
    let d = s.ddpm_step_with_noise(&x, 300, &eps, &z)?;
    assert_eq!(host(&a.sample), host(&d.sample));
    // t = 0: the mean is x0_hat, and the rng is not advanced.
    let mut rng = SeededRng::new(13);
    let e = s.ddpm_step(&x, 0, &eps, &mut rng)?;
    assert_eq!(rng, SeededRng::new(13));
    assert!(max_abs_diff(&e.sample, &e.x0_hat) < 1e-6);
    Ok(())
}

// ---------------------------------------------------------------------------------------
// DDIM

#[test]
fn ddim_eta0_with_true_eps_recovers_x0_in_one_step() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(14);
    let eps = normal_batch(15);
    for t in [0usize, 1, 37, 199, 200, 600, 999] {
        let xt = s.q_sample(&x0, &[t], &eps)?;
        let mut rng = SeededRng::new(0);
        let out = s.ddim_step(&xt, t, None, &eps, 0.0, &mut rng)?;
        let tol = 1e-6 / s.alpha_bar(t)?.sqrt() as f32;
        let err = max_abs_diff(&out.sample, &x0);
        assert!(err < tol, "t {t}: error {err}");
        assert_eq!(host(&out.sample), host(&out.x0_hat));
        // Any eta: the step onto the clean sample has sigma = 0 and draws nothing.
        let out1 = s.ddim_step(&xt, t, None, &eps, 1.0, &mut rng)?;
        assert_eq!(host(&out1.sample), host(&out.sample));
        assert_eq!(rng, SeededRng::new(0));
    }
    Ok(())
}

#[test]
fn ddim_eta0_is_consistent_with_q_sample() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(16);
    let eps = normal_batch(17);
    for (t, t_prev) in [
        (1usize, 0usize),
        (200, 150),
        (200, 0),
        (999, 19),
        (999, 998),
    ] {
        let xt = s.q_sample(&x0, &[t], &eps)?;
        let out = s.ddim_step(&xt, t, Some(t_prev), &eps, 0.0, &mut SeededRng::new(0))?;
        let expect = s.q_sample(&x0, &[t_prev], &eps)?;
        // The f32 rounding of x_t (relative 6e-8) is amplified by sqrt(abar_prev / abar_t).
        let tol = 1e-6 * max_abs(&xt).max(1.0) / s.alpha_bar(t)?.sqrt() as f32;
        let err = max_abs_diff(&out.sample, &expect);
        assert!(err < tol, "{t} -> {t_prev}: error {err} (tol {tol})");
    }
    Ok(())
}

#[test]
fn ddim_eta1_is_the_ddpm_posterior() -> TestResult {
    let s = NoiseSchedule::default();
    let x = normal_batch(18);
    let eps = normal_batch(19);
    let z = normal_batch(20);
    // Adjacent steps: DDIM with eta = 1 is exactly the ancestral DDPM step.
    for t in [1usize, 50, 200, 999] {
        let ddim = s.ddim_step_with_noise(&x, t, Some(t - 1), &eps, 1.0, &z)?;
        let ddpm = s.ddpm_step_with_noise(&x, t, &eps, &z)?;
        let err = max_abs_diff(&ddim.sample, &ddpm.sample);
        assert!(err < 1e-5, "t {t}: ddim(eta=1) vs ddpm {err}");
        let sigma = s.ddim_sigma(t, Some(t - 1), 1.0)?;
        let var = s.posterior(t)?.variance;
        assert!((sigma * sigma - var).abs() < 1e-15, "t {t}: sigma^2");
    }
    // Arbitrary pairs: sigma^2 is the posterior variance between the two levels
    // (beta_eff = 1 - abar_t / abar_prev), and it scales linearly with eta.
    for (t, p) in [(200usize, 150usize), (999, 500), (20, 0)] {
        let (at, ap) = (s.alpha_bar(t)?, s.alpha_bar(p)?);
        let var = (1.0 - ap) / (1.0 - at) * (1.0 - at / ap);
        let sigma = s.ddim_sigma(t, Some(p), 1.0)?;
        assert!((sigma * sigma - var).abs() < 1e-15);
        assert!((s.ddim_sigma(t, Some(p), 0.5)? - 0.5 * sigma).abs() < 1e-15);
        assert_eq!(s.ddim_sigma(t, Some(p), 0.0)?, 0.0);
    }
    Ok(())
}

#[test]
fn ddim_argument_errors() -> TestResult {
    let s = NoiseSchedule::default();
    let x = normal_batch(21);
    let mut rng = SeededRng::new(0);
    assert!(is_invalid(s.ddim_sigma(100, Some(100), 0.0)));
    assert!(is_invalid(s.ddim_sigma(100, Some(150), 0.0)));
    assert!(is_invalid(s.ddim_sigma(100, Some(50), 1.5)));
    assert!(is_invalid(s.ddim_sigma(100, Some(50), -0.1)));
    assert!(is_invalid(s.ddim_sigma(100, Some(50), f64::NAN)));
    assert!(is_candle_invalid(s.ddim_step(
        &x,
        100,
        Some(100),
        &x,
        0.0,
        &mut rng
    )));
    assert!(is_candle_invalid(s.ddim_invert_step(
        &x,
        Some(100),
        100,
        &x
    )));
    assert!(is_candle_invalid(s.ddim_invert_step(&x, Some(100), 50, &x)));
    let wrong = Tensor::zeros((1, 2), DType::F32, &Device::Cpu)?;
    assert!(is_candle_invalid(s.ddim_step_with_noise(
        &x,
        100,
        Some(50),
        &x,
        1.0,
        &wrong
    )));
    assert!(is_candle_invalid(
        s.ddpm_step_with_noise(&x, 100, &x, &wrong)
    ));
    Ok(())
}

#[test]
fn ddim_invert_step_with_true_eps_equals_q_sample() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(22);
    let eps = normal_batch(23);
    // From the clean sample: exactly q_sample with that eps.
    let out = s.ddim_invert_step(&x0, None, 200, &eps)?;
    assert!(max_abs_diff(&out.sample, &s.q_sample(&x0, &[200], &eps)?) < 1e-6);
    assert_eq!(host(&out.x0_hat), host(&x0));
    // From a noisy level.
    for (t, t_next) in [(0usize, 1usize), (49, 99), (150, 200), (500, 999)] {
        let xt = s.q_sample(&x0, &[t], &eps)?;
        let out = s.ddim_invert_step(&xt, Some(t), t_next, &eps)?;
        let err = max_abs_diff(&out.sample, &s.q_sample(&x0, &[t_next], &eps)?);
        assert!(err < 1e-5, "{t} -> {t_next}: {err}");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Respacing

#[test]
fn respacing_conventions_and_edge_cases() -> TestResult {
    assert_eq!(respaced_timesteps(1000, 1, 200)?, vec![200]);
    assert_eq!(respaced_timesteps(1000, 4, 200)?, vec![200, 150, 99, 49]);
    assert_eq!(respaced_timesteps(1000, 10, 999)?[..3], [999, 899, 799]);
    let fifty = respaced_timesteps(1000, 50, 999)?;
    assert_eq!(fifty.len(), 50);
    assert_eq!((fifty[0], fifty[1], fifty[49]), (999, 979, 19));
    // n_steps > up_to: clamped to the full chain, 0 included.
    let full: Vec<usize> = (0..=200).rev().collect();
    assert_eq!(respaced_timesteps(1000, 201, 200)?, full);
    assert_eq!(respaced_timesteps(1000, 500, 200)?, full);
    assert_eq!(respaced_timesteps(1000, 5, 3)?, vec![3, 2, 1, 0]);
    assert_eq!(respaced_timesteps(1000, 7, 0)?, vec![0]);
    assert_eq!(respaced_timesteps(1, 1, 0)?, vec![0]);
    // Errors.
    assert!(is_invalid(respaced_timesteps(1000, 0, 200)));
    assert!(is_invalid(respaced_timesteps(1000, 10, 1000)));
    // Invariants over many cases: starts at up_to, strictly decreasing, one entry per step,
    // and the strides (including the last one onto the clean level "-1") differ by <= 1.
    for up_to in [0usize, 1, 2, 7, 199, 200, 999] {
        for n in 1..=260 {
            let ts = respaced_timesteps(1000, n, up_to)?;
            assert_eq!(ts.len(), n.min(up_to + 1));
            assert_eq!(ts[0], up_to);
            assert!(ts.windows(2).all(|w| w[1] < w[0]), "{n} {up_to}: {ts:?}");
            let mut levels: Vec<i64> = ts.iter().map(|&t| t as i64).collect();
            levels.push(-1);
            let strides: Vec<i64> = levels.windows(2).map(|w| w[0] - w[1]).collect();
            let (lo, hi) = (strides.iter().min(), strides.iter().max());
            assert!(matches!((lo, hi), (Some(lo), Some(hi)) if hi - lo <= 1));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Loops

/// An eps-model that is a fixed, smooth, nonlinear function of (x, t).
fn fixed_model(x: &Tensor, t: usize) -> candle_core::Result<Tensor> {
    let tf = t as f64 / 1000.0;
    x.tanh()?.affine(0.3 * (1.0 + tf), 0.0)? + x.affine(0.2, 0.1 * (3.0 * tf).sin())?
}

#[test]
fn ddim_inversion_then_sampling_round_trips() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(24);
    let mut rng = SeededRng::new(0);
    for eps_at in [InversionTimestep::Current, InversionTimestep::Target] {
        let mut errors = Vec::new();
        for n_steps in [10usize, 50, 201] {
            let xt = s.ddim_invert(fixed_model, &x0, 200, n_steps, eps_at)?;
            // The inversion really moved the sample.
            assert!(max_abs_diff(&xt, &x0) > 0.1);
            let back = s.ddim_sample(fixed_model, &xt, 200, n_steps, 0.0, &mut rng)?;
            errors.push(max_abs_diff(&back, &x0));
        }
        eprintln!("round trip to t = 200, {eps_at:?}: max error {errors:?} for 10/50/201 steps");
        // First-order method: the error shrinks with the step size, and is small with
        // many small steps.
        assert!(
            errors[0] > errors[1] && errors[1] > errors[2],
            "{eps_at:?}: {errors:?}"
        );
        assert!(errors[2] < 2e-3, "{eps_at:?}: {errors:?}");
    }
    // eta = 0 never touches the rng.
    assert_eq!(rng, SeededRng::new(0));
    Ok(())
}

#[test]
fn ddim_sample_with_oracle_model_returns_x0_and_reports_steps() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(25);
    let eps = normal_batch(26);
    let xt = s.q_sample(&x0, &[200], &eps)?;
    let oracle = |x: &Tensor, t: usize| s.eps_from_x0(x, &[t], &x0);
    let timesteps = respaced_timesteps(1000, 5, 200)?;
    for eta in [0.0, 0.5, 1.0] {
        let mut seen = Vec::new();
        let mut rng = SeededRng::new(27);
        let out = s.ddim_sample_with_callback(
            oracle,
            &xt,
            &timesteps,
            eta,
            &mut rng,
            |step: &SampleStep<'_>| {
                seen.push((
                    step.index,
                    step.t,
                    step.t_prev,
                    max_abs_diff(step.x0_hat, &x0),
                ));
                Ok(())
            },
        )?;
        assert!(max_abs_diff(&out, &x0) < 1e-4, "eta {eta}");
        let expect: Vec<(usize, usize, Option<usize>)> = vec![
            (0, 200, Some(160)),
            (1, 160, Some(120)),
            (2, 120, Some(79)),
            (3, 79, Some(39)),
            (4, 39, None),
        ];
        assert_eq!(timesteps, vec![200, 160, 120, 79, 39]);
        let got: Vec<_> = seen.iter().map(|&(i, t, p, _)| (i, t, p)).collect();
        assert_eq!(got, expect);
        assert!(seen.iter().all(|s| s.3 < 1e-4), "previews: {seen:?}");
    }
    // Same seed, same result; another seed, another result (eta > 0, non-oracle model).
    let run = |seed: u64| {
        s.ddim_sample(fixed_model, &xt, 200, 5, 0.7, &mut SeededRng::new(seed))
            .map(|t| host(&t))
    };
    assert_eq!(run(1)?, run(1)?);
    assert_ne!(run(1)?, run(2)?);
    Ok(())
}

#[test]
fn ddim_sample_callback_error_cancels_and_bad_lists_fail() -> TestResult {
    let s = NoiseSchedule::default();
    let x = normal_batch(28);
    let mut calls = 0;
    let mut model_calls = 0;
    let r = s.ddim_sample_with_callback(
        |x: &Tensor, t: usize| {
            model_calls += 1;
            fixed_model(x, t)
        },
        &x,
        &[200, 100, 0],
        0.0,
        &mut SeededRng::new(0),
        |_: &SampleStep<'_>| {
            calls += 1;
            Err(candle_core::Error::Msg("cancelled".into()))
        },
    );
    assert!(matches!(r, Err(e) if e.to_string().contains("cancelled")));
    assert_eq!((calls, model_calls), (1, 1));
    let mut rng = SeededRng::new(0);
    let nop = |_: &SampleStep<'_>| Ok(());
    for bad in [&[][..], &[100, 100], &[50, 100], &[1000, 0]] {
        let r = s.ddim_sample_with_callback(fixed_model, &x, bad, 0.0, &mut rng, nop);
        assert!(is_candle_invalid(r), "{bad:?} accepted");
        let r = s.ddim_invert_timesteps(fixed_model, &x, bad, InversionTimestep::Current);
        assert!(is_candle_invalid(r), "{bad:?} accepted by inversion");
    }
    assert!(is_candle_invalid(s.ddim_sample(
        fixed_model,
        &x,
        200,
        0,
        0.0,
        &mut rng
    )));
    assert!(is_candle_invalid(s.ddim_sample(
        fixed_model,
        &x,
        200,
        5,
        2.0,
        &mut rng
    )));
    Ok(())
}

#[test]
fn ddim_invert_calls_the_model_at_the_documented_timesteps() -> TestResult {
    let s = NoiseSchedule::default();
    let x0 = data_batch(29);
    for (eps_at, expect) in [
        (InversionTimestep::Current, vec![0usize, 49, 99, 150]),
        (InversionTimestep::Target, vec![49, 99, 150, 200]),
    ] {
        let mut ts = Vec::new();
        s.ddim_invert(
            |x: &Tensor, t: usize| {
                ts.push(t);
                fixed_model(x, t)
            },
            &x0,
            200,
            4,
            eps_at,
        )?;
        assert_eq!(ts, expect, "{eps_at:?}");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Timestep sampling

/// rand's generators plug in through a one-line adapter.
struct RandSource<R>(R);

impl<R: rand::RngCore> RandomSource for RandSource<R> {
    fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}

#[test]
fn timestep_sampler_validation_and_serde() -> TestResult {
    let w = |small_t_max, small_t_prob| TimestepSampling::Weighted {
        small_t_max,
        small_t_prob,
    };
    assert!(is_invalid(TimestepSampler::uniform(0)));
    assert!(is_invalid(TimestepSampler::new(w(999, 0.5), 1000)));
    assert!(is_invalid(TimestepSampler::new(w(998, 0.0), 1000)));
    assert!(is_invalid(TimestepSampler::new(w(200, 1.0), 1000)));
    assert!(is_invalid(TimestepSampler::new(w(200, f32::NAN), 1000)));
    assert!(TimestepSampler::new(w(998, 0.5), 1000).is_ok());

    let json = serde_json::to_string(&w(200, 0.5))?;
    assert_eq!(
        json,
        r#"{"kind":"weighted","small_t_max":200,"small_t_prob":0.5}"#
    );
    assert_eq!(
        serde_json::from_str::<TimestepSampling>(&json)?,
        w(200, 0.5)
    );
    let uniform = serde_json::from_str::<TimestepSampling>(r#"{"kind":"uniform"}"#)?;
    assert_eq!(uniform, TimestepSampling::default());
    Ok(())
}

#[test]
fn weighted_timesteps_keep_the_objective_unbiased() -> TestResult {
    use rand::SeedableRng;
    let sampler = TimestepSampler::new(
        TimestepSampling::Weighted {
            small_t_max: 200,
            small_t_prob: 0.5,
        },
        1000,
    )?;
    // p sums to 1, weights average 1 under p, and E_p[w L] is the uniform mean of any L.
    let p: Vec<f64> = (0..1000).map(|t| sampler.probability(t)).collect();
    assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    assert!((p[0] - 0.5 / 201.0).abs() < 1e-15 && (p[999] - 0.5 / 799.0).abs() < 1e-15);
    let loss = |t: usize| 1.0 + (t as f64 / 37.0).sin() + t as f64 / 500.0;
    let weighted: f64 = (0..1000)
        .map(|t| p[t] * f64::from(sampler.loss_weight(t)) * loss(t))
        .sum();
    let uniform: f64 = (0..1000).map(loss).sum::<f64>() / 1000.0;
    assert!((weighted - uniform).abs() < 1e-6, "{weighted} vs {uniform}");
    assert_eq!(sampler.loss_weight(1000), 0.0);
    assert_eq!(sampler.probability(1000), 0.0);

    // Empirically: half the draws are <= 200, all are in range, both parts are covered.
    let mut rng = RandSource(rand::rngs::StdRng::seed_from_u64(5));
    let draws = sampler.sample_batch(100_000, &mut rng);
    assert!(draws.iter().all(|&t| t < 1000));
    let small = draws.iter().filter(|&&t| t <= 200).count() as f64 / draws.len() as f64;
    assert!((small - 0.5).abs() < 0.01, "small fraction {small}");
    assert!(draws.contains(&0) && draws.contains(&200) && draws.contains(&201));
    assert!(draws.contains(&999));
    let mean_w: f64 = sampler
        .loss_weights(&draws)
        .iter()
        .map(|&w| f64::from(w))
        .sum::<f64>()
        / draws.len() as f64;
    assert!((mean_w - 1.0).abs() < 0.01, "mean weight {mean_w}");

    // Uniform: weight 1, every value reachable, about uniform.
    let u = TimestepSampler::uniform(1000)?;
    assert_eq!(u.loss_weight(17), 1.0);
    let mut counts = [0usize; 10];
    let mut rng = SeededRng::new(6);
    for _ in 0..100_000 {
        counts[u.sample(&mut rng) / 100] += 1;
    }
    assert!(
        counts.iter().all(|&c| (9_500..10_500).contains(&c)),
        "{counts:?}"
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Random source

#[test]
fn seeded_rng_stream_is_pinned() {
    // Reference values from a Python transliteration of the xoshiro256++ and SplitMix64
    // reference C code (SplitMix64 from seed 0 starts 0xe220a8397b1dcdaf, the published value).
    let mut rng = SeededRng::new(42);
    let got: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
    assert_eq!(
        got,
        vec![
            0xd076_4d4f_4476_689f,
            0x519e_4174_576f_3791,
            0xfbe0_7cfb_0c24_ed8c
        ]
    );
}

#[test]
fn randn_is_standard_normal_and_deterministic() -> TestResult {
    let dev = Device::Cpu;
    let a = randn(&mut SeededRng::new(1), (7, 5, 3), DType::F32, &dev)?;
    let b = randn(&mut SeededRng::new(1), (7, 5, 3), DType::F32, &dev)?;
    assert_eq!(host(&a), host(&b));
    assert_eq!(a.dims(), &[7, 5, 3]);
    let big = host(&randn(&mut SeededRng::new(2), 200_001, DType::F32, &dev)?);
    let n = big.len() as f64;
    let mean = big.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = big
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / n;
    let fourth = big.iter().map(|&v| f64::from(v).powi(4)).sum::<f64>() / n;
    assert!(
        mean.abs() < 0.01 && (var - 1.0).abs() < 0.01,
        "{mean} {var}"
    );
    assert!((fourth - 3.0).abs() < 0.05, "kurtosis {fourth}");
    assert!(max_abs(&Tensor::new(big.as_slice(), &dev)?) < 6.5);
    let like = randn_like(&a.to_dtype(DType::F64)?, &mut SeededRng::new(1))?;
    assert_eq!(like.dtype(), DType::F64);
    assert_eq!(host(&like), host(&a));
    // below() stays in range and covers it.
    let mut rng = SeededRng::new(3);
    let mut seen = [false; 7];
    for _ in 0..1000 {
        seen[rng.below(7) as usize] = true;
    }
    assert!(seen.iter().all(|&s| s));
    assert_eq!(rng.below(0), 0);
    Ok(())
}
