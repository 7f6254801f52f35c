//! Exponential moving average of the parameters: the weights that ship.

use candle_core::{Result, Tensor, Var};

/// Shadow copies of parameters, updated as `shadow = d * shadow + (1 - d) * param` with the
/// warmed-up decay `d = min(decay, (1 + k) / (10 + k))` at update `k` (0-based): early on the
/// average forgets the random initialisation quickly, so short runs ship usable weights.
pub struct Ema {
    decay: f64,
    shadow: Vec<Tensor>,
}

impl Ema {
    /// Starts the average at the parameters' current values.
    pub fn new(params: &[(String, Var)], decay: f64) -> Result<Self> {
        let shadow = params
            .iter()
            .map(|(_, p)| p.as_tensor().detach().copy())
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { decay, shadow })
    }

    /// The decay used at update `k` (0-based).
    pub fn decay_at(&self, k: u64) -> f64 {
        self.decay.min((1.0 + k as f64) / (10.0 + k as f64))
    }

    /// Folds the parameters' current values into the average as update `k` (0-based; the
    /// trainer passes its step count, so a resumed run continues the same schedule).
    pub fn update(&mut self, params: &[(String, Var)], k: u64) -> Result<()> {
        let d = self.decay_at(k);
        for (s, (_, p)) in self.shadow.iter_mut().zip(params) {
            *s = ((&*s * d)? + (p.as_tensor().detach() * (1.0 - d))?)?;
        }
        Ok(())
    }

    /// The averaged tensors, in the parameters' order.
    pub fn tensors(&self) -> &[Tensor] {
        &self.shadow
    }

    /// Replaces the averages (when resuming).
    pub fn set(&mut self, shadow: Vec<Tensor>) {
        self.shadow = shadow;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn averages() {
        let p = Var::new(&[0.0f32], &Device::Cpu).expect("var");
        let params = vec![("p".to_string(), p.clone())];
        let mut ema = Ema::new(&params, 0.5).expect("ema");
        p.set(&Tensor::new(&[4.0f32], &Device::Cpu).expect("t"))
            .expect("set");
        // Update 0 uses min(0.5, 1/10) = 0.1: 0.1 * 0 + 0.9 * 4.
        ema.update(&params, 0).expect("update");
        let v = ema.tensors()[0].to_vec1::<f32>().expect("v")[0];
        assert!((v - 3.6).abs() < 1e-6, "{v}");
        // Late updates use the configured decay: 0.5 * 3.6 + 0.5 * 4.
        ema.update(&params, 1000).expect("update");
        let v = ema.tensors()[0].to_vec1::<f32>().expect("v")[0];
        assert!((v - 3.8).abs() < 1e-6, "{v}");
        assert_eq!(ema.decay_at(0), 0.1);
        assert_eq!(ema.decay_at(10_000), 0.5);
    }
}
