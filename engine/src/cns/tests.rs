use super::test_support::tiny_unet;
use super::*;
use crate::diffusion::ScheduleConfig;
use candle_core::DType;

#[test]
fn trilinear_sampling_interpolates_and_differentiates() {
    let dev = Device::Cpu;
    // f(x, y, z) = x + 10 y + 100 z on channel 0, its negative on channel 1.
    let n = 4;
    let data: Vec<f32> = (0..2)
        .flat_map(|ch| {
            (0..n * n * n).map(move |i| {
                let (x, y, z) = (i / (n * n), (i / n) % n, i % n);
                let v = x as f32 + 10.0 * y as f32 + 100.0 * z as f32;
                if ch == 0 { v } else { -v }
            })
        })
        .collect();
    let f =
        Var::from_tensor(&Tensor::from_vec(data, (1, 2, n, n, n), &dev).expect("t")).expect("v");
    let pts = [Vec3::new(1.0, 2.0, 3.0), Vec3::new(0.5, 1.25, 2.75)];
    let s = sample_trilinear(f.as_tensor(), &pts).expect("samples");
    let v: Vec<Vec<f32>> = s.to_vec2().expect("values");
    assert!((v[0][0] - 321.0).abs() < 1e-4);
    assert!((v[0][1] - (0.5 + 12.5 + 275.0)).abs() < 1e-3);
    assert!((v[1][1] + (0.5 + 12.5 + 275.0)).abs() < 1e-3);
    let grads = s.sum_all().expect("sum").backward().expect("backward");
    let g = grads.get(f.as_tensor()).expect("gradient reaches F");
    // Each point spreads a total weight of 1 per channel.
    let total = g.sum_all().expect("s").to_scalar::<f32>().expect("f");
    assert!((total - 4.0).abs() < 1e-4, "{total}");
}

#[test]
fn optimisation_moves_features_towards_targets_and_stops() {
    let unet = tiny_unet();
    let dev = Device::Cpu;
    let schedule = NoiseSchedule::new(ScheduleConfig::default()).expect("schedule");
    let mut rng = SeededRng::new(9);
    let x0 = randn(&mut rng, (1, 2, 8, 8, 8), &dev);
    let z0 = randn(&mut rng, (1, 8), &dev);
    let session =
        CnsSession::new(&unet, &schedule, &x0, &z0, CnsConfig::default()).expect("session");
    // Target: copy F0 from one corner region to another ("copy" in miniature).
    let source: Vec<Vec3> = (0..2)
        .flat_map(|i| (0..2).map(move |j| Vec3::new(i as f32, j as f32, 1.0)))
        .collect();
    let target: Vec<Vec3> = source
        .iter()
        .map(|p| *p + Vec3::new(5.0, 5.0, 4.0))
        .collect();
    let values = session.f0_at(&source).expect("source values");
    let targets = FeatureTargets {
        points: target,
        values,
    };
    let mut seen = 0;
    let result = session
        .optimize(&targets, |r| {
            seen += 1;
            assert_eq!(r.step, seen);
            Ok(())
        })
        .expect("optimises");
    let first = result.losses[0];
    let last = *result.losses.last().expect("steps");
    assert!(last < first, "loss did not fall: {first} -> {last}");
    assert!(result.steps <= CnsConfig::default().max_steps);
    if result.steps < CnsConfig::default().max_steps {
        assert!(last < first / 3.0, "stopped early without meeting the rule");
    }
    // Cancel: an error from the callback stops at once.
    let err = session
        .optimize(&targets, |r| {
            if r.step == 2 {
                Err(Error::Cancelled)
            } else {
                Ok(())
            }
        })
        .expect_err("cancelled");
    assert!(matches!(err, Error::Cancelled));
    // An empty region is an error before any work.
    let empty = FeatureTargets {
        points: vec![],
        values: Tensor::zeros((16, 0), DType::F32, &dev).expect("t"),
    };
    assert!(session.optimize(&empty, |_| Ok(())).is_err());
}

fn randn(rng: &mut SeededRng, shape: impl Into<candle_core::Shape>, dev: &Device) -> Tensor {
    crate::diffusion::randn(rng, shape, DType::F32, dev).expect("noise")
}
