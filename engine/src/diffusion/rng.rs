//! The explicit random source of the samplers: a tiny trait, a seedable generator and
//! standard-normal tensors drawn from it.
//!
//! Diffusion sampling must be reproducible from a seed (tests, "forward noising with a fixed
//! seed" in DESIGN §4), and the same seed must give the same noise on every device. candle's
//! `Tensor::randn` draws from an unseedable thread rng on the CPU, so noise is generated here
//! on the host and uploaded. Any generator can be used by implementing [`RandomSource`]
//! (one method, e.g. forwarding `rand::RngCore::next_u64`).

use candle_core::{DType, Device, Result, Shape, Tensor};

/// A source of uniformly distributed 64-bit words; everything else is derived from it.
pub trait RandomSource {
    /// The next uniformly distributed `u64`.
    fn next_u64(&mut self) -> u64;

    /// A uniform `f64` in `[0, 1)` with 53 random bits.
    fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform integer in `0..n` without modulo bias (Lemire's method); `0` when `n == 0`.
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            return 0;
        }
        let threshold = n.wrapping_neg() % n;
        loop {
            let m = u128::from(self.next_u64()) * u128::from(n);
            if (m as u64) >= threshold {
                return (m >> 64) as u64;
            }
        }
    }

    /// Two independent standard normal samples (Box-Muller).
    fn standard_normal_pair(&mut self) -> (f64, f64) {
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        let r = (-2.0 * u1.ln()).sqrt();
        let phi = std::f64::consts::TAU * u2;
        (r * phi.cos(), r * phi.sin())
    }
}

impl<R: RandomSource + ?Sized> RandomSource for &mut R {
    fn next_u64(&mut self) -> u64 {
        (**self).next_u64()
    }
}

/// xoshiro256++ (Blackman and Vigna), seeded through SplitMix64: fast, small, reproducible.
///
/// Not cryptographic. The stream for a seed is fixed forever (tests pin it).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SeededRng {
    state: [u64; 4],
}

impl SeededRng {
    /// A generator whose whole stream is determined by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            sm = sm.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self {
            state: [next(), next(), next(), next()],
        }
    }

    /// The generator's full state, to save in a checkpoint.
    pub fn state(&self) -> [u64; 4] {
        self.state
    }

    /// A generator continuing exactly from a saved [`SeededRng::state`].
    pub fn from_state(state: [u64; 4]) -> Self {
        Self { state }
    }
}

impl RandomSource for SeededRng {
    fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }
}

/// A tensor of independent standard normal samples drawn from `rng`.
///
/// The values depend only on the rng state and the element count (row-major order), not on
/// the device: the noise is generated on the host in `f64`, rounded to `f32` and uploaded.
/// `dtype` must be a float type.
pub fn randn(
    rng: &mut impl RandomSource,
    shape: impl Into<Shape>,
    dtype: DType,
    device: &Device,
) -> Result<Tensor> {
    let shape = shape.into();
    let n = shape.elem_count();
    let mut data = Vec::with_capacity(n + 1);
    while data.len() < n {
        let (a, b) = rng.standard_normal_pair();
        data.push(a as f32);
        data.push(b as f32);
    }
    data.truncate(n);
    let t = Tensor::from_vec(data, shape, device)?;
    if dtype == DType::F32 {
        Ok(t)
    } else {
        t.to_dtype(dtype)
    }
}

/// Standard normal noise with the shape, dtype and device of `x` (see [`randn`]).
pub fn randn_like(x: &Tensor, rng: &mut impl RandomSource) -> Result<Tensor> {
    randn(rng, x.shape().clone(), x.dtype(), x.device())
}
