//! Tests of the wavelet module: exact reconstruction, equality with PyWavelets, size rules,
//! local support and a timing printout.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::*;
use crate::geometry::Volume;

fn random_array(shape: [usize; 3], seed: u64) -> Array3 {
    let mut rng = StdRng::seed_from_u64(seed);
    Array3::from_fn(shape, |_, _, _| rng.random_range(-1.0..1.0))
}

#[test]
fn perfect_reconstruction_all_wavelets_modes_levels() {
    let shapes = [[64, 64, 64], [32, 20, 17], [7, 1, 3], [1, 1, 1], [2, 9, 5]];
    for (s, &shape) in shapes.iter().enumerate() {
        let x = random_array(shape, 17 + s as u64);
        for w in Wavelet::ALL {
            for m in Mode::ALL {
                for levels in 1..=3 {
                    let c = wavedec3(&x, w, m, levels).expect("wavedec3");
                    assert_eq!(c.levels(), levels);
                    let y = waverec3(&c).expect("waverec3");
                    assert_eq!(y.shape, shape);
                    let err = x.max_abs_diff(&y);
                    assert!(
                        err < 1e-5,
                        "{w:?} {m:?} {levels} levels {shape:?}: max error {err}"
                    );
                }
            }
        }
    }
}

#[test]
fn single_level_round_trip_and_subband_shapes() {
    let x = random_array([13, 8, 11], 3);
    for w in Wavelet::ALL {
        for m in Mode::ALL {
            let c = dwt3(&x, w, m).expect("dwt3");
            let nc = x.shape.map(|n| dwt_coeff_len(n, w, m));
            assert_eq!(c.approx.shape, nc);
            assert!(c.details.iter().all(|d| d.shape == nc));
            let y = idwt3(&c, w, m).expect("idwt3");
            assert!(x.max_abs_diff(&y) < 1e-5, "{w:?} {m:?}");
            // pywt.idwtn's uncropped size is accepted too and starts with the same values.
            let full = nc.map(|n| idwt_len(n, w, m));
            let y_full = idwt3(&Coeffs1 { shape: full, ..c }, w, m).expect("idwt3 full");
            assert_eq!(y_full.shape, full);
            let cropped = Array3::from_fn(x.shape, |i, j, k| y_full.get(i, j, k));
            assert!(x.max_abs_diff(&cropped) < 1e-5, "{w:?} {m:?} full");
        }
    }
}

#[test]
fn zero_levels_is_identity() {
    let x = random_array([4, 5, 6], 5);
    let c = wavedec3(&x, Wavelet::Bior68, Mode::Zero, 0).expect("wavedec3");
    assert_eq!(c.approx, x);
    assert_eq!(waverec3(&c).expect("waverec3"), x);
}

// Reference: `python3 tests/fixtures/wavelet/make_fixture.py` (PyWavelets 1.8.0, numpy
// 2.4.6), which runs `pywt.wavedecn(x, wavelet, mode=mode, level=2)` for wavelet in
// (haar, bior6.8) and mode in (zero, periodic, periodization) on the closed-form volume
// rebuilt by `fixture_input` below (12x10x9, or 6x5x4 for bior6.8 zero/periodic, whose
// coefficient arrays are much larger), and stores every coefficient array as little-endian
// f32 in `wavedecn.f32`, indexed by `wavedecn.json`.

#[derive(serde::Deserialize)]
struct Fixture {
    pywt_version: String,
    cases: Vec<FixtureCase>,
}

#[derive(serde::Deserialize)]
struct FixtureCase {
    wavelet: String,
    mode: String,
    shape: [usize; 3],
    levels: usize,
    arrays: Vec<FixtureArray>,
}

#[derive(serde::Deserialize)]
struct FixtureArray {
    level: usize,
    key: String,
    shape: [usize; 3],
    offset: usize,
}

const FIXTURE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/wavelet");

/// The input of `make_fixture.py`: float64 formula rounded to f32.
fn fixture_input(shape: [usize; 3]) -> Array3 {
    Array3::from_fn(shape, |i, j, k| {
        let (i, j, k) = (i as f64, j as f64, k as f64);
        ((0.9 * i + 0.4 * j).sin() * (0.7 * k - 0.3 * i).cos() + 0.05 * (i - 2.0 * j + k)) as f32
    })
}

#[test]
fn matches_pywt_wavedecn() {
    let index = std::fs::read_to_string(format!("{FIXTURE_DIR}/wavedecn.json"))
        .expect("read wavedecn.json");
    let fixture: Fixture = serde_json::from_str(&index).expect("parse wavedecn.json");
    assert_eq!(fixture.pywt_version, "1.8.0");
    let bytes = std::fs::read(format!("{FIXTURE_DIR}/wavedecn.f32")).expect("read wavedecn.f32");
    let values: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(fixture.cases.len(), 6);
    let mut compared = 0;
    let mut max_err = 0.0_f32;
    for case in &fixture.cases {
        let w = Wavelet::ALL
            .into_iter()
            .find(|w| w.pywt_name() == case.wavelet)
            .expect("known wavelet");
        let m = Mode::ALL
            .into_iter()
            .find(|m| m.pywt_name() == case.mode)
            .expect("known mode");
        let x = fixture_input(case.shape);
        let c = wavedec3(&x, w, m, case.levels).expect("wavedec3");
        assert_eq!(case.arrays.len(), 1 + 7 * case.levels);
        for a in &case.arrays {
            let ours = if a.level == 0 {
                assert_eq!(a.key, "aaa");
                &c.approx
            } else {
                let band = DETAIL_KEYS
                    .iter()
                    .position(|k| *k == a.key)
                    .expect("detail key");
                &c.details[a.level - 1][band]
            };
            let what = format!("{} {} level {} {}", case.wavelet, case.mode, a.level, a.key);
            assert_eq!(ours.shape, a.shape, "{what}: shape");
            let reference = &values[a.offset..a.offset + ours.len()];
            let err = ours
                .data
                .iter()
                .zip(reference)
                .fold(0.0_f32, |e, (p, q)| e.max((p - q).abs()));
            assert!(err < 1e-5, "{what}: max error {err}");
            max_err = max_err.max(err);
            compared += ours.len();
        }
        let y = waverec3(&c).expect("waverec3");
        assert!(x.max_abs_diff(&y) < 1e-5);
    }
    assert_eq!(compared, values.len(), "every fixture value compared");
    println!("{compared} coefficients match pywt, max abs error {max_err:e}");
}

#[test]
fn size_rules_match_pywt() {
    // pywt.dwt_coeff_len / dwt_max_level values.
    let bior = Wavelet::Bior68;
    assert_eq!(dwt_coeff_len(64, bior, Mode::Zero), 40);
    assert_eq!(dwt_coeff_len(40, bior, Mode::Periodic), 28);
    assert_eq!(dwt_coeff_len(256, bior, Mode::Zero), 136);
    assert_eq!(dwt_coeff_len(76, bior, Mode::Zero), 46); // NWD: 256 -> 136 -> 76 -> 46
    assert_eq!(dwt_coeff_len(64, bior, Mode::Periodization), 32);
    assert_eq!(dwt_coeff_len(9, bior, Mode::Periodization), 5);
    assert_eq!(dwt_coeff_len(9, Wavelet::Haar, Mode::Zero), 5);
    assert_eq!(idwt_len(40, bior, Mode::Zero), 64);
    assert_eq!(idwt_len(5, bior, Mode::Periodization), 10);
    for (n, b, h) in [
        (1, 0, 0),
        (16, 0, 4),
        (33, 0, 5),
        (34, 1, 5),
        (64, 1, 6),
        (256, 3, 8),
    ] {
        assert_eq!(dwt_max_level(n, bior), b, "bior6.8 n={n}");
        assert_eq!(dwt_max_level(n, Wavelet::Haar), h, "haar n={n}");
    }
    assert_eq!(dwtn_max_level([64, 20, 17], Wavelet::Haar), 4);

    // DESIGN §5: 16^3 from 64^3 in two levels.
    let x = random_array([64, 64, 64], 1);
    let c = wavedec3(&x, bior, Mode::Periodization, 2).expect("wavedec3");
    assert_eq!(c.approx.shape, [16, 16, 16]);
    assert_eq!(c.details[0][0].shape, [16, 16, 16]);
    assert_eq!(c.details[1][6].shape, [32, 32, 32]);
    assert_eq!(c.shapes, vec![[32, 32, 32], [64, 64, 64]]);
}

#[test]
fn filters_are_pywt_banks() {
    for w in Wavelet::ALL {
        let b = w.filter_bank();
        let f = w.filter_len();
        for filter in [b.dec_lo, b.dec_hi, b.rec_lo, b.rec_hi] {
            assert_eq!(filter.len(), f);
        }
        // Alternating-flip relations of pywt's banks: rec_lo[i] = (-1)^(i+1) dec_hi[i],
        // rec_hi[i] = (-1)^i dec_lo[i].
        for i in 0..f {
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            assert_eq!(b.rec_lo[i], -sign * b.dec_hi[i], "{w:?} rec_lo[{i}]");
            assert_eq!(b.rec_hi[i], sign * b.dec_lo[i], "{w:?} rec_hi[{i}]");
        }
        let lo_sum: f64 = b.dec_lo.iter().sum();
        assert!((lo_sum - std::f64::consts::SQRT_2).abs() < 1e-12, "{w:?}");
        let hi_sum: f64 = b.dec_hi.iter().sum();
        assert!(hi_sum.abs() < 1e-12, "{w:?}");
    }
}

#[test]
fn coefficients_keep_local_support() {
    let n = 64;
    for w in Wavelet::ALL {
        for m in Mode::ALL {
            for levels in 1..=2 {
                let support = approx_support(w, levels);
                // A unit impulse at fine cell p (chosen away from the border).
                let p = [28_usize, 32, 36];
                let mut x = Array3::zeros([n, n, n]);
                x.set(p[0], p[1], p[2], 1.0);
                let c = wavedec3(&x, w, m, levels).expect("wavedec3");
                let a = &c.approx;
                let mut best = (0.0_f32, [0_usize; 3]);
                for i in 0..a.shape[0] {
                    for j in 0..a.shape[1] {
                        for k in 0..a.shape[2] {
                            let v = a.get(i, j, k);
                            if v.abs() > best.0 {
                                best = (v.abs(), [i, j, k]);
                            }
                            if v == 0.0 {
                                continue;
                            }
                            for (axis, o) in [i, j, k].into_iter().enumerate() {
                                let centre = approx_center(w, m, levels, o as f32);
                                let r = support.analysis_radius;
                                // 'periodic' wraps each level with its own coefficient count,
                                // so windows that cross the border see the far side.
                                let wraps = centre - r < 0.0 || centre + r > (n - 1) as f32;
                                if m == Mode::Periodic && wraps {
                                    continue;
                                }
                                let d = (centre - p[axis] as f32).abs();
                                assert!(
                                    d <= support.analysis_radius + 1e-3,
                                    "{w:?} {m:?} L{levels}: coefficient {:?} at distance {d}",
                                    [i, j, k]
                                );
                            }
                        }
                    }
                }
                // The largest response sits on the coefficient nearest the impulse.
                for (&pa, &peak) in p.iter().zip(&best.1) {
                    let expect = approx_index(w, m, levels, pa as f32);
                    assert!(
                        (peak as f32 - expect).abs() <= 0.5 + 1e-3,
                        "{w:?} {m:?} L{levels}: peak {:?}, expected index {expect}",
                        best.1
                    );
                }

                // Synthesis: one coarse coefficient spreads over its synthesis radius only.
                let shape = a.shape;
                let mut c = c;
                c.zero_details();
                c.approx.data.fill(0.0);
                let o = [shape[0] / 2, shape[1] / 2 + 1, shape[2] / 2 - 1];
                c.approx.set(o[0], o[1], o[2], 1.0);
                let y = waverec3(&c).expect("waverec3");
                for i in 0..n {
                    for j in 0..n {
                        for k in 0..n {
                            if y.get(i, j, k) == 0.0 {
                                continue;
                            }
                            for (axis, q) in [i, j, k].into_iter().enumerate() {
                                let centre = approx_center(w, m, levels, o[axis] as f32);
                                let d = (q as f32 - centre).abs();
                                assert!(
                                    d <= support.synthesis_radius + 1e-3,
                                    "{w:?} {m:?} L{levels}: cell {:?} at distance {d}",
                                    [i, j, k]
                                );
                            }
                        }
                    }
                }
            }
        }
    }
    // The documented positions.
    assert_eq!(
        approx_center(Wavelet::Bior68, Mode::Periodization, 2, 5.0),
        20.0
    );
    assert_eq!(approx_center(Wavelet::Bior68, Mode::Zero, 2, 5.0), -4.0);
    assert_eq!(approx_center(Wavelet::Haar, Mode::Zero, 1, 3.0), 6.5);
    assert_eq!(
        detail_center(Wavelet::Bior68, Mode::Periodization, 1, 3.0),
        7.0
    );
    assert_eq!(detail_center(Wavelet::Bior68, Mode::Zero, 1, 3.0), -1.0);
    assert_eq!(
        approx_support(Wavelet::Bior68, 2),
        Support {
            analysis_radius: 24.0,
            synthesis_radius: 15.0
        }
    );
}

#[test]
fn volume_conversions() {
    let v = Volume::from_fn(5, |i, j, k| (i * 100 + j * 10 + k) as f32);
    let a = Array3::from(&v);
    assert_eq!(a.shape, [5, 5, 5]);
    assert_eq!(a.get(1, 2, 3), v.get(1, 2, 3));
    let back = Volume::try_from(a).expect("cubic");
    assert_eq!(back, v);
    assert!(Volume::try_from(Array3::zeros([4, 4, 5])).is_err());
    let moved: Array3 = v.clone().into();
    assert_eq!(moved.data, v.data);
}

#[test]
fn invalid_inputs_are_errors() {
    let w = Wavelet::Bior68;
    let m = Mode::Zero;
    assert!(dwt3(&Array3::zeros([0, 3, 3]), w, m).is_err());
    let bad = Array3 {
        shape: [2, 2, 2],
        data: vec![0.0; 7],
    };
    assert!(dwt3(&bad, w, m).is_err());
    let x = random_array([8, 8, 8], 9);
    assert!(wavedec3(&x, w, m, MAX_LEVELS + 1).is_err());
    let mut c = dwt3(&x, w, m).expect("dwt3");
    c.shape = [30, 8, 8];
    assert!(idwt3(&c, w, m).is_err());
    let mut c = dwt3(&x, w, m).expect("dwt3");
    c.details[3] = Array3::zeros([1, 1, 1]);
    assert!(idwt3(&c, w, m).is_err());
    let mut c = wavedec3(&x, w, m, 2).expect("wavedec3");
    c.shapes.pop();
    assert!(waverec3(&c).is_err());
}

#[test]
#[ignore = "timing printout: cargo test -p cns-edit-engine wavelet_timing -- --ignored --nocapture"]
fn wavelet_timing() {
    let x = random_array([64, 64, 64], 2);
    for m in [Mode::Periodization, Mode::Zero] {
        let w = Wavelet::Bior68;
        // Warm up (thread pool, page faults).
        let c = wavedec3(&x, w, m, 3).expect("wavedec3");
        let _ = waverec3(&c).expect("waverec3");
        let reps = 20;
        let mut dec = std::time::Duration::ZERO;
        let mut rec = std::time::Duration::ZERO;
        for _ in 0..reps {
            let t0 = std::time::Instant::now();
            let c = wavedec3(&x, w, m, 3).expect("wavedec3");
            let t1 = std::time::Instant::now();
            let y = waverec3(&c).expect("waverec3");
            let t2 = std::time::Instant::now();
            std::hint::black_box(&y);
            dec += t1 - t0;
            rec += t2 - t1;
        }
        let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3 / reps as f64;
        println!(
            "64^3 bior6.8 {} 3 levels: wavedec3 {:.2} ms, waverec3 {:.2} ms, total {:.2} ms ({} threads)",
            m.pywt_name(),
            ms(dec),
            ms(rec),
            ms(dec + rec),
            rayon::current_num_threads()
        );
    }
}
