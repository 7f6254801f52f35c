//! Exponential moving average of the parameters: the weights that ship.

use candle_core::{Result, Tensor, Var};

/// Shadow copies of parameters, updated as `shadow = decay * shadow + (1 - decay) * param`.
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

    /// Folds the parameters' current values into the average.
    pub fn update(&mut self, params: &[(String, Var)]) -> Result<()> {
        for (s, (_, p)) in self.shadow.iter_mut().zip(params) {
            *s = ((&*s * self.decay)? + (p.as_tensor().detach() * (1.0 - self.decay))?)?;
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
        ema.update(&params).expect("update");
        assert_eq!(ema.tensors()[0].to_vec1::<f32>().expect("v"), vec![2.0]);
    }
}
