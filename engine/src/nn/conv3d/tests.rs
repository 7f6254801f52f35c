//! Conv3d against a naive loop (forward) and central finite differences (gradients), in f64.

use super::*;
use candle_core::{Device, Var};

fn tensor(dims: &[usize], seed: u64) -> Tensor {
    crate::nn::testing::tensor(dims, seed)
}

/// The definition: `y[b, o, z, y, x] = sum over c, kz, ky, kx of w[o, c, kz, ky, kx] *
/// x[b, c, z s + kz - p, y s + ky - p, x s + kx - p]` (zero outside).
fn naive(x: &Tensor, w: &Tensor, cfg: Conv3dConfig) -> Vec<f64> {
    let g = geometry(x.dims(), w.dims(), cfg).unwrap();
    let xs: Vec<f64> = x.flatten_all().unwrap().to_vec1().unwrap();
    let ws: Vec<f64> = w.flatten_all().unwrap().to_vec1().unwrap();
    let mut y = vec![0.0; g.b * g.o * g.out_volume()];
    let (s, p) = (g.stride as isize, g.pad as isize);
    for b in 0..g.b {
        for o in 0..g.o {
            for z in 0..g.od {
                for yy in 0..g.oh {
                    for xx in 0..g.ow {
                        let mut acc = 0.0;
                        for c in 0..g.c {
                            for kz in 0..g.kd {
                                for ky in 0..g.kh {
                                    for kx in 0..g.kw {
                                        let iz = z as isize * s + kz as isize - p;
                                        let iy = yy as isize * s + ky as isize - p;
                                        let ix = xx as isize * s + kx as isize - p;
                                        if iz < 0
                                            || iy < 0
                                            || ix < 0
                                            || iz >= g.d as isize
                                            || iy >= g.h as isize
                                            || ix >= g.w as isize
                                        {
                                            continue;
                                        }
                                        let xi = (((b * g.c + c) * g.d + iz as usize) * g.h
                                            + iy as usize)
                                            * g.w
                                            + ix as usize;
                                        let wi =
                                            (((o * g.c + c) * g.kd + kz) * g.kh + ky) * g.kw + kx;
                                        acc += ws[wi] * xs[xi];
                                    }
                                }
                            }
                        }
                        y[(((b * g.o + o) * g.od + z) * g.oh + yy) * g.ow + xx] = acc;
                    }
                }
            }
        }
    }
    y
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// (batch, in, out, [d, h, w], k, stride, padding): stride 1 and 2, 1x1x1, non-cubic volumes,
/// padding 0, 1 and 2.
type Case = (usize, usize, usize, [usize; 3], usize, usize, usize);

const CASES: &[Case] = &[
    (1, 1, 1, [3, 3, 3], 3, 1, 1),
    (2, 3, 4, [4, 5, 6], 3, 1, 1),
    (2, 3, 2, [6, 5, 4], 3, 2, 1),
    (2, 4, 3, [3, 4, 5], 1, 1, 0),
    (1, 2, 3, [5, 6, 4], 3, 1, 0),
    (2, 2, 2, [4, 4, 5], 2, 2, 0),
    (1, 2, 2, [3, 3, 4], 3, 1, 2),
    (3, 2, 3, [4, 4, 4], 1, 2, 0),
];

fn cfg(stride: usize, padding: usize) -> Conv3dConfig {
    Conv3dConfig { padding, stride }
}

/// Runs the custom op with a given chunk budget (small budgets exercise chunking).
fn conv_with_budget(x: &Tensor, w: &Tensor, cfg: Conv3dConfig, budget: usize) -> Tensor {
    let g = geometry(x.dims(), w.dims(), cfg).unwrap();
    x.apply_op2(w, Conv3dOp { g, budget }).unwrap()
}

#[test]
fn forward_matches_naive_loop() {
    for (i, &(b, c, o, [d, h, wd], k, s, p)) in CASES.iter().enumerate() {
        let x = tensor(&[b, c, d, h, wd], 10 + i as u64);
        let w = tensor(&[o, c, k, k, k], 20 + i as u64);
        let want = naive(&x, &w, cfg(s, p));
        let got: Vec<f64> = conv3d(&x, &w, cfg(s, p))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(max_abs_diff(&got, &want) < 1e-12, "case {i}");
        // One plane per chunk, a chunk straddling batch items, and the composed path.
        for budget in [1, 3 * c * k * k * k * h * wd] {
            let got: Vec<f64> = conv_with_budget(&x, &w, cfg(s, p), budget)
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            assert!(
                max_abs_diff(&got, &want) < 1e-12,
                "case {i} budget {budget}"
            );
        }
        let composed: Vec<f64> = conv3d_composed(&x, &w, cfg(s, p))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(max_abs_diff(&composed, &want) < 1e-12, "case {i} composed");
    }
}

#[test]
fn forward_f32_matches_f64() {
    let x = tensor(&[2, 8, 6, 7, 5], 1);
    let w = tensor(&[5, 8, 3, 3, 3], 2);
    let want: Vec<f64> = conv3d(&x, &w, Conv3dConfig::same(3))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let x32 = x.to_dtype(DType::F32).unwrap();
    let w32 = w.to_dtype(DType::F32).unwrap();
    let got: Vec<f64> = conv3d(&x32, &w32, Conv3dConfig::same(3))
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert!(max_abs_diff(&got, &want) < 1e-4);
}

/// Checks d(sum(conv(x, w) * r))/dx and /dw from autograd against central differences.
fn check_gradients(x0: &Tensor, w0: &Tensor, cfg: Conv3dConfig, budget: usize, label: &str) {
    let x = Var::from_tensor(x0).unwrap();
    let w = Var::from_tensor(w0).unwrap();
    let y = conv_with_budget(x.as_tensor(), w.as_tensor(), cfg, budget);
    let r = tensor(y.dims(), 99);
    let loss = |x: &Tensor, w: &Tensor| -> f64 {
        let y = naive(x, w, cfg);
        let r: Vec<f64> = r.flatten_all().unwrap().to_vec1().unwrap();
        y.iter().zip(&r).map(|(a, b)| a * b).sum()
    };
    let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
    let eps = 1e-5;
    for (var, name) in [(&x, "x"), (&w, "w")] {
        let grad: Vec<f64> = grads
            .get(var.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let base: Vec<f64> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        let dims = var.dims().to_vec();
        let mut fd = vec![0.0; base.len()];
        for i in 0..base.len() {
            let mut plus = base.clone();
            plus[i] += eps;
            let mut minus = base.clone();
            minus[i] -= eps;
            let plus = Tensor::from_vec(plus, dims.as_slice(), &Device::Cpu).unwrap();
            let minus = Tensor::from_vec(minus, dims.as_slice(), &Device::Cpu).unwrap();
            fd[i] = if name == "x" {
                (loss(&plus, w0) - loss(&minus, w0)) / (2.0 * eps)
            } else {
                (loss(x0, &plus) - loss(x0, &minus)) / (2.0 * eps)
            };
        }
        let err = max_abs_diff(&grad, &fd);
        assert!(err < 1e-7, "{label}: d/d{name} off by {err}");
    }
}

#[test]
fn gradients_match_finite_differences() {
    for (i, &(b, c, o, [d, h, wd], k, s, p)) in CASES.iter().enumerate() {
        let x = tensor(&[b, c, d, h, wd], 30 + i as u64);
        let w = tensor(&[o, c, k, k, k], 40 + i as u64);
        check_gradients(&x, &w, cfg(s, p), CHUNK_ELEMS, &format!("case {i}"));
        check_gradients(
            &x,
            &w,
            cfg(s, p),
            1,
            &format!("case {i}, one plane per chunk"),
        );
        let straddle = 3 * c * k * k * k * h * wd;
        check_gradients(
            &x,
            &w,
            cfg(s, p),
            straddle,
            &format!("case {i}, straddling"),
        );
    }
}

#[test]
fn gradient_of_the_composed_path_agrees() {
    let x = Var::from_tensor(&tensor(&[2, 3, 4, 5, 4], 5)).unwrap();
    let w = Var::from_tensor(&tensor(&[2, 3, 3, 3, 3], 6)).unwrap();
    for cfg in [Conv3dConfig::same(3), Conv3dConfig::down(3)] {
        let r = tensor(conv3d(&x, &w, cfg).unwrap().dims(), 7);
        let g1 = (conv3d(&x, &w, cfg).unwrap() * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g2 = (conv3d_composed(&x, &w, cfg).unwrap() * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [&x, &w] {
            let a: Vec<f64> = g1.get(v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            let b: Vec<f64> = g2.get(v).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            assert!(max_abs_diff(&a, &b) < 1e-12);
        }
    }
}

#[test]
fn layer_with_bias_and_its_gradients() {
    let varmap = candle_nn::VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F64, &Device::Cpu);
    let conv = Conv3d::new(vb.pp("conv"), 3, 4, 3, Conv3dConfig::same(3)).unwrap();
    let names: Vec<String> = {
        let data = varmap.data().lock().unwrap();
        let mut names: Vec<String> = data.keys().cloned().collect();
        names.sort();
        names
    };
    assert_eq!(names, ["conv.bias", "conv.weight"]);
    assert_eq!(conv.weight().dims(), [4, 3, 3, 3, 3]);
    let x = tensor(&[2, 3, 4, 4, 4], 8);
    let y = conv.forward(&x).unwrap();
    assert_eq!(y.dims(), [2, 4, 4, 4, 4]);
    let bias: Vec<f64> = conv.bias().unwrap().to_vec1().unwrap();
    let want = naive(&x, conv.weight(), Conv3dConfig::same(3));
    let got: Vec<f64> = y.flatten_all().unwrap().to_vec1().unwrap();
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let o = (i / 64) % 4;
        assert!((g - w - bias[o]).abs() < 1e-12);
    }
    // d(sum y)/d bias[o] = number of output voxels per channel; x is not a variable, so it
    // gets no gradient.
    let grads = y.sum_all().unwrap().backward().unwrap();
    let db: Vec<f64> = grads.get(conv.bias().unwrap()).unwrap().to_vec1().unwrap();
    assert_eq!(db, vec![128.0; 4]);
    assert!(grads.get(conv.weight()).is_some());
    assert!(grads.get(&x).is_none());
}

#[test]
fn shape_errors_are_clear() {
    let x = tensor(&[1, 3, 4, 4, 4], 1);
    let err = conv3d(&x, &tensor(&[2, 4, 3, 3, 3], 2), Conv3dConfig::same(3)).unwrap_err();
    assert!(
        err.to_string().contains("expects 4 input channels"),
        "{err}"
    );
    let err = conv3d(&x, &tensor(&[2, 3, 3, 3], 2), Conv3dConfig::same(3)).unwrap_err();
    assert!(err.to_string().contains("weight must be"), "{err}");
    let err = conv3d(
        &tensor(&[3, 4, 4, 4], 1),
        &tensor(&[2, 3, 3, 3, 3], 2),
        cfg(1, 1),
    );
    assert!(err.unwrap_err().to_string().contains("input must be"));
    let err = conv3d(
        &tensor(&[1, 3, 2, 4, 4], 1),
        &tensor(&[2, 3, 3, 3, 3], 2),
        cfg(1, 0),
    );
    assert!(
        err.unwrap_err()
            .to_string()
            .contains("smaller than the kernel")
    );
    let err = conv3d(&x, &tensor(&[2, 3, 3, 3, 3], 2), cfg(0, 1));
    assert!(err.unwrap_err().to_string().contains("stride"));
    let x32 = x.to_dtype(DType::F32).unwrap();
    let err = conv3d(&x32, &tensor(&[2, 3, 3, 3, 3], 2), cfg(1, 1));
    assert!(err.unwrap_err().to_string().contains("F32"));
}

#[test]
fn f32_gradients_match_f64() {
    let grads = |dtype: DType| {
        let x = Var::from_tensor(&tensor(&[2, 6, 5, 4, 6], 11).to_dtype(dtype).unwrap()).unwrap();
        let w = Var::from_tensor(&tensor(&[4, 6, 3, 3, 3], 12).to_dtype(dtype).unwrap()).unwrap();
        let r = tensor(&[2, 4, 5, 4, 6], 13).to_dtype(dtype).unwrap();
        let y = conv3d(&x, &w, Conv3dConfig::same(3)).unwrap();
        let g = (y * r).unwrap().sum_all().unwrap().backward().unwrap();
        [&x, &w].map(|v| {
            let t = g.get(v).unwrap().to_dtype(DType::F64).unwrap();
            t.flatten_all().unwrap().to_vec1::<f64>().unwrap()
        })
    };
    for (a, b) in grads(DType::F32).iter().zip(&grads(DType::F64)) {
        assert!(max_abs_diff(a, b) < 1e-4);
    }
}

#[test]
fn non_contiguous_input_is_accepted() {
    let x = tensor(&[2, 4, 3, 5, 4], 3).transpose(2, 4).unwrap();
    let w = tensor(&[2, 4, 3, 3, 3], 4);
    let want = naive(&x.contiguous().unwrap(), &w, Conv3dConfig::same(3));
    let got: Vec<f64> = conv3d(&x, &w, Conv3dConfig::same(3))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert!(max_abs_diff(&got, &want) < 1e-12);
}

/// Shapes for the direct (f32) path, run with each instruction set: (batch, in, out,
/// [d, h, w], k, stride, padding). Together they cover 1, 2 and 3 registers of output channels
/// (and of input channels in the input gradient), 16-, 8- and 4-voxel tiles (AVX-512) and
/// 3-voxel tiles (AVX2) with and without a partial last tile, tiles of 1, 2 and 4 rows with and
/// without leftover rows, channel counts that are not multiples of 8, 1x1x1 kernels, stride 2,
/// padding 0, 1 and 2, and batches.
const DIRECT_CASES: &[Case] = &[
    (1, 16, 8, [4, 5, 4], 3, 1, 1),
    (2, 16, 48, [3, 4, 4], 3, 1, 1),
    (1, 16, 16, [16, 16, 16], 3, 1, 1),
    (2, 8, 16, [6, 5, 16], 3, 1, 1),
    (1, 48, 16, [4, 4, 8], 3, 1, 1),
    (2, 32, 32, [4, 4, 4], 3, 1, 1),
    (3, 20, 40, [3, 4, 9], 3, 1, 1),
    (1, 13, 48, [5, 3, 7], 3, 1, 0),
    (2, 5, 3, [4, 5, 6], 3, 1, 2),
    (2, 16, 16, [8, 6, 16], 3, 2, 1),
    (1, 24, 20, [5, 7, 9], 3, 2, 1),
    (2, 40, 8, [6, 6, 6], 2, 2, 0),
    (1, 48, 16, [4, 5, 16], 1, 1, 0),
    (2, 7, 33, [3, 4, 5], 1, 1, 0),
    (1, 16, 20, [9, 8, 9], 1, 1, 0),
    (1, 16, 16, [6, 6, 6], 1, 2, 0),
    // The planar path (stride 1, rows of at least 16 voxels with AVX-512, 8 with AVX2): one
    // input channel and rows of 2 vectors and a bit, a partial block of outputs, more
    // channels than the channels-last kernels take, padding 0 and 2, a 2^3 kernel (taps not
    // in rows of 3).
    (1, 1, 16, [6, 5, 33], 3, 1, 1),
    (2, 16, 7, [4, 6, 16], 3, 1, 1),
    (1, 64, 20, [3, 3, 20], 3, 1, 1),
    (1, 8, 12, [4, 4, 18], 3, 1, 0),
    (1, 6, 9, [4, 5, 20], 3, 1, 2),
    (2, 12, 16, [3, 4, 17], 2, 1, 0),
    // Four registers of output channels on the channels-last kernels (rows under 8 voxels),
    // 56 and 64 input channels, stride 2.
    (2, 64, 32, [4, 4, 6], 3, 1, 1),
    (1, 56, 64, [3, 5, 6], 3, 1, 1),
    (1, 64, 56, [4, 4, 4], 3, 2, 1),
];

/// Autograd gradients of `sum(conv3d(x, w) * r)` wrt `x` and `w`, as f64.
fn autograd(x: &Tensor, w: &Tensor, r: &Tensor, cfg: Conv3dConfig) -> [Vec<f64>; 2] {
    let x = Var::from_tensor(x).unwrap();
    let w = Var::from_tensor(w).unwrap();
    let y = conv3d(&x, &w, cfg).unwrap();
    let g = (y * r).unwrap().sum_all().unwrap().backward().unwrap();
    [&x, &w].map(|v| {
        let t = g.get(v).unwrap().to_dtype(DType::F64).unwrap();
        t.flatten_all().unwrap().to_vec1::<f64>().unwrap()
    })
}

/// Largest `|a - b| / max(1, |b|)`.
fn max_rel_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / y.abs().max(1.0))
        .fold(0.0, f64::max)
}

/// The instruction sets of the direct path, each forced in turn by the direct-path tests.
const ISAS: [direct::Isa; 2] = [direct::Isa::Avx512, direct::Isa::Avx2];

/// Runs `f` with the direct path forced to `isa` on this thread and checks that it ran exactly
/// `passes` direct passes (forward, input or weight gradient), all with `isa`, when the CPU
/// has it (none otherwise).
fn with_isa(isa: direct::Isa, passes: usize, label: &str, f: impl FnOnce()) {
    let ((), ran) = direct::with_isa(Some(isa), f);
    let mut want = [0; 2];
    if isa.available() {
        want[isa as usize] = passes;
    } else {
        eprintln!("{label}: the CPU lacks {isa:?}, its direct path is not tested");
    }
    assert_eq!(
        ran, want,
        "{label}: direct passes run with [AVX-512, AVX2] when forcing {isa:?}"
    );
}

#[test]
fn direct_path_matches_naive_loop_and_f64_gradients() {
    for isa in ISAS {
        for (i, &case) in DIRECT_CASES.iter().enumerate() {
            // One forward, then the forward and both gradients of the f32 autograd (the f64
            // ones take the im2col path).
            let label = format!("case {i}, {isa:?}");
            with_isa(isa, 4, &label, || check_direct_case(i, case, isa));
        }
    }
}

/// The direct path (with `isa` selected) against the naive loop and the f64 gradients.
fn check_direct_case(i: usize, (b, c, o, [d, h, wd], k, s, p): Case, isa: direct::Isa) {
    let cfg = cfg(s, p);
    let x = tensor(&[b, c, d, h, wd], 50 + i as u64);
    let w = tensor(&[o, c, k, k, k], 60 + i as u64);
    let g = geometry(x.dims(), w.dims(), cfg).unwrap();
    if !direct::runs(&g) {
        assert!(
            !isa.available(),
            "case {i}: the direct path should run with {isa:?}"
        );
    }
    let (x32, w32) = (
        x.to_dtype(DType::F32).unwrap(),
        w.to_dtype(DType::F32).unwrap(),
    );
    let got: Vec<f64> = crate::nn::testing::flat(
        &conv3d(&x32, &w32, cfg)
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap(),
    );
    let want = naive(&x, &w, cfg);
    let err = max_rel_diff(&got, &want);
    assert!(err < 2e-4, "case {i}, {isa:?}: forward off by {err}");
    // The f64 gradients take the im2col path, checked against finite differences above.
    let r = tensor(&[b, o, g.od, g.oh, g.ow], 70 + i as u64);
    let want = autograd(&x, &w, &r, cfg);
    let got = autograd(&x32, &w32, &r.to_dtype(DType::F32).unwrap(), cfg);
    for (name, a, e) in [("x", &got[0], &want[0]), ("w", &got[1], &want[1])] {
        let err = max_rel_diff(a, e);
        assert!(err < 2e-4, "case {i}, {isa:?}: d/d{name} off by {err}");
    }
}

#[test]
fn direct_path_layer_with_and_without_bias() {
    for isa in ISAS {
        // Two forward passes: without and with the bias.
        with_isa(isa, 2, &format!("{isa:?}"), || {
            layer_with_and_without_bias(isa)
        });
    }
}

/// A [`Conv3d`] layer on the direct path (with `isa` selected) against the naive loop.
fn layer_with_and_without_bias(isa: direct::Isa) {
    let x = tensor(&[2, 8, 6, 6, 8], 80);
    let w = tensor(&[16, 8, 3, 3, 3], 81);
    let bias = tensor(&[16], 82);
    let cfg = Conv3dConfig::same(3);
    let g = geometry(x.dims(), w.dims(), cfg).unwrap();
    assert!(direct::runs(&g) || !isa.available());
    let want = naive(&x, &w, cfg);
    let bias_v: Vec<f64> = bias.to_vec1().unwrap();
    let f32 = |t: &Tensor| t.to_dtype(DType::F32).unwrap();
    for with_bias in [false, true] {
        let layer = Conv3d::from_tensors(f32(&w), with_bias.then(|| f32(&bias)), cfg);
        let y = layer.forward(&f32(&x)).unwrap();
        let got = crate::nn::testing::flat(&y.to_dtype(DType::F64).unwrap());
        let vol = g.out_volume();
        for (j, (a, e)) in got.iter().zip(&want).enumerate() {
            let shift = if with_bias {
                bias_v[(j / vol) % 16]
            } else {
                0.0
            };
            assert!(
                (a - e - shift).abs() < 1e-4,
                "{isa:?}, bias {with_bias}: {a} vs {e}"
            );
        }
    }
}

/// The layer's fused convolution + bias op against the convolution followed by the separate
/// bias op: values and the gradients of input, weight and bias, on the direct path (3^3
/// channels-last and planar, pointwise, f32), on im2col (more than 64 channels, rows under 8 voxels) and in f64.
#[test]
fn fused_bias_matches_the_separate_bias_op() {
    let cases: [([usize; 5], [usize; 5], DType, f64); 5] = [
        ([2, 8, 5, 6, 7], [16, 8, 3, 3, 3], DType::F32, 1e-4),
        ([2, 8, 3, 4, 17], [16, 8, 3, 3, 3], DType::F32, 1e-4),
        ([2, 8, 5, 6, 7], [12, 8, 1, 1, 1], DType::F32, 1e-4),
        ([1, 70, 4, 4, 4], [72, 70, 3, 3, 3], DType::F32, 1e-3),
        ([2, 3, 4, 4, 4], [4, 3, 3, 3, 3], DType::F64, 1e-10),
    ];
    for (i, (dx, dw, dtype, tol)) in cases.into_iter().enumerate() {
        let to = |t: Tensor| t.to_dtype(dtype).unwrap();
        let x = Var::from_tensor(&to(tensor(&dx, 90 + i as u64))).unwrap();
        let w = Var::from_tensor(&to(tensor(&dw, 95 + i as u64))).unwrap();
        let b = Var::from_tensor(&to(tensor(&[dw[0]], 99 + i as u64))).unwrap();
        let cfg = Conv3dConfig::same(dw[2]);
        let layer = Conv3d::from_tensors(w.as_tensor().clone(), Some(b.as_tensor().clone()), cfg);
        let fused = layer.forward(&x).unwrap();
        let separate = crate::nn::add_channel_bias(&conv3d(&x, &w, cfg).unwrap(), &b).unwrap();
        let flat = |t: &Tensor| crate::nn::testing::flat(&t.to_dtype(DType::F64).unwrap());
        let scale = |v: &[f64]| v.iter().fold(1.0f64, |m, a| m.max(a.abs()));
        let close = |a: &Tensor, e: &Tensor, what: &str| {
            let (a, e) = (flat(a), flat(e));
            let err = max_abs_diff(&a, &e) / scale(&e);
            assert!(err < tol, "case {i} {what}: relative error {err}");
        };
        close(&fused, &separate, "values");
        let r = to(tensor(fused.dims(), 120 + i as u64));
        let g1 = (&fused * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g2 = (&separate * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for (v, what) in [(&x, "dx"), (&w, "dw"), (&b, "dbias")] {
            close(g1.get(v).unwrap(), g2.get(v).unwrap(), what);
        }
    }
}
