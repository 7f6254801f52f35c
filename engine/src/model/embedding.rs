//! Sinusoidal timestep embeddings (guided-diffusion's `timestep_embedding`).

use candle_core::{DType, Device, Result, Tensor};

/// Embeds timesteps `t` (`[batch]`, any float dtype) as `[batch, dim]`: `cos` of the first half
/// of the frequencies, `sin` of the second, frequencies `max_period^(-i / half)`.
pub fn timestep_embedding(t: &Tensor, dim: usize, max_period: f64) -> Result<Tensor> {
    let half = dim / 2;
    let device: &Device = t.device();
    let freqs: Vec<f32> = (0..half)
        .map(|i| (-(max_period.ln()) * i as f64 / half as f64).exp() as f32)
        .collect();
    let freqs = Tensor::from_vec(freqs, (1, half), device)?;
    let args = t
        .to_dtype(DType::F32)?
        .unsqueeze(1)?
        .broadcast_mul(&freqs)?;
    let mut emb = Tensor::cat(&[args.cos()?, args.sin()?], 1)?;
    if dim % 2 == 1 {
        let pad = Tensor::zeros((t.dim(0)?, 1), DType::F32, device)?;
        emb = Tensor::cat(&[emb, pad], 1)?;
    }
    Ok(emb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_closed_form() {
        let t = Tensor::new(&[0f32, 10.0, 999.0], &Device::Cpu).expect("tensor");
        let e = timestep_embedding(&t, 8, 10000.0).expect("embedding");
        assert_eq!(e.dims(), &[3, 8]);
        let v: Vec<Vec<f32>> = e.to_vec2().expect("values");
        // t = 0: cos = 1, sin = 0.
        assert_eq!(&v[0][..4], &[1.0; 4]);
        assert_eq!(&v[0][4..], &[0.0; 4]);
        // t = 10, i = 1: freq = 10000^(-1/4) = 0.1.
        assert!((v[1][1] - (1.0f32).cos()).abs() < 1e-5);
        assert!((v[1][5] - (1.0f32).sin()).abs() < 1e-5);
    }
}
