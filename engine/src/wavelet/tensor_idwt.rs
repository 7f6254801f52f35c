//! One level of the inverse DWT as candle tensor operations: a tensor product of one
//! synthesis matrix ([`synthesis_matrix`]) per axis, equal to [`idwt3`](super::idwt3) and
//! differentiable, for losses and fits that go through the transform (the detail decoder's
//! surface loss, fitting a coarse volume to the decoder).

use candle_core::{Device, Tensor};

use super::{Mode, Wavelet, dwt_coeff_len, synthesis_matrix};

/// The inverse DWT of one level to an `n^3` volume.
#[derive(Clone, Debug)]
pub struct TensorIdwt {
    /// `[2 nc, n]`: the transposed synthesis matrix of one axis.
    synthesis_t: Tensor,
    nc: usize,
    n: usize,
}

impl TensorIdwt {
    /// The transform to `n^3` samples with wavelet `w` and border mode `m`.
    pub fn new(n: usize, w: Wavelet, m: Mode, device: &Device) -> candle_core::Result<Self> {
        let nc = dwt_coeff_len(n, w, m);
        let matrix = synthesis_matrix(nc, n, w, m);
        let synthesis_t = Tensor::from_vec(matrix, (n, 2 * nc), device)?
            .t()?
            .contiguous()?;
        Ok(Self { synthesis_t, nc, n })
    }

    /// Coefficients per axis (the input's size).
    pub fn coeff_len(&self) -> usize {
        self.nc
    }

    /// Samples per axis (the output's size).
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether the output is empty (never, for a real transform).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// `[b, 8, nc, nc, nc]` (the approximation, then the bands in
    /// [`DETAIL_KEYS`](super::DETAIL_KEYS) order) -> `[b, n, n, n]`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (b, c, ..) = x.dims5()?;
        let (nc, n) = (self.nc, self.n);
        if c != 8 || x.dims()[2..] != [nc; 3] {
            candle_core::bail!("idwt of {:?}, expected [b, 8, {nc}, {nc}, {nc}]", x.dims());
        }
        // Band index = 4 d0 + 2 d1 + d2 (d: detail along that axis). The last axis first, as
        // idwt3; each pass brings (d, i) of its axis last and multiplies by the matrix.
        let x = x.reshape(vec![b, 2, 2, 2, nc, nc, nc])?;
        let x = x.permute([0, 1, 2, 4, 5, 3, 6])?.contiguous()?; // b d0 d1 i0 i1 d2 i2
        let x = x
            .reshape((b * 4 * nc * nc, 2 * nc))?
            .matmul(&self.synthesis_t)?;
        let x = x.reshape(vec![b, 2, 2, nc, nc, n])?; // b d0 d1 i0 i1 o2
        let x = x.permute([0, 1, 3, 5, 2, 4])?.contiguous()?; // b d0 i0 o2 d1 i1
        let x = x
            .reshape((b * 2 * nc * n, 2 * nc))?
            .matmul(&self.synthesis_t)?;
        let x = x.reshape((b, 2, nc, n, n))?; // b d0 i0 o2 o1
        let x = x.permute([0, 3, 4, 1, 2])?.contiguous()?; // b o2 o1 d0 i0
        let x = x.reshape((b * n * n, 2 * nc))?.matmul(&self.synthesis_t)?;
        x.reshape((b, n, n, n))?.permute([0, 3, 2, 1])?.contiguous()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wavelet::{Array3, Coeffs1, idwt3};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    #[test]
    fn the_tensor_idwt_is_idwt3() {
        let mut rng = StdRng::seed_from_u64(3);
        for (w, m, n) in [
            (Wavelet::Bior68, Mode::Periodization, 16),
            (Wavelet::Bior68, Mode::Periodization, 32),
            (Wavelet::Haar, Mode::Periodization, 8),
        ] {
            let idwt = TensorIdwt::new(n, w, m, &Device::Cpu).expect("idwt");
            let nc = idwt.coeff_len();
            assert_eq!(idwt.len(), n);
            let bands: Vec<Vec<f32>> = (0..8)
                .map(|_| {
                    (0..nc * nc * nc)
                        .map(|_| rng.random_range(-1.0..1.0))
                        .collect()
                })
                .collect();
            let array = |v: &Vec<f32>| Array3 {
                shape: [nc; 3],
                data: v.clone(),
            };
            let coeffs = Coeffs1 {
                approx: array(&bands[0]),
                details: std::array::from_fn(|k| array(&bands[k + 1])),
                shape: [n; 3],
            };
            let want = idwt3(&coeffs, w, m).expect("idwt3");
            let x = Tensor::from_vec(bands.concat(), (1, 8, nc, nc, nc), &Device::Cpu).expect("x");
            let got: Vec<f32> = idwt
                .forward(&x)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1())
                .expect("idwt");
            let worst = got
                .iter()
                .zip(&want.data)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(
                worst < 1e-5,
                "{w:?} n {n}: tensor idwt differs from idwt3 by {worst}"
            );
        }
    }

    #[test]
    fn a_wrong_input_shape_is_refused() {
        let idwt =
            TensorIdwt::new(16, Wavelet::Haar, Mode::Periodization, &Device::Cpu).expect("idwt");
        let x = Tensor::zeros((1, 7, 8, 8, 8), candle_core::DType::F32, &Device::Cpu).expect("x");
        assert!(idwt.forward(&x).is_err());
    }
}
