//! The shape model (DESIGN §3): a z-conditioned diffusion U-Net over the coarse wavelet volume,
//! the encoder that maps a shape to its code z, and the detail decoder that adds the finer
//! wavelet coefficients. One file per block kind:
//!
//! - [`codec`]: TSDF <-> (x0, z) and x0 -> TSDF through the detail decoder;
//! - [`coarse_fit`]: the x0 whose decode matches a shape best (Adam through the decode);
//! - `fit_ops`: the coarse fit's gather and band loss as fused CPU ops;
//! - [`config`]: the architecture settings stored beside the weights;
//! - [`embedding`]: sinusoidal timestep embeddings;
//! - [`resblock`]: residual blocks conditioned on the timestep and on z;
//! - [`unet`]: the U-Net, with `features` / `finish` split at output block J;
//! - [`encoder`]: volume -> z; [`detail`]: coarse volume -> detail coefficients;
//! - [`flops`]: FLOP counts of one pass, for the benchmarks;
//! - [`generate`]: DDIM decoding from noise or from x_t with z, and the z refinement;
//! - [`prior`]: a Gaussian over codes for sampling new shapes;
//! - [`sampler_defaults`]: a model folder's sampler settings (`sampler.json`);
//! - [`sketch`]: z -> an estimate of the coarse volume, where the sampler starts;
//! - [`tensor_decode`]: the decode as tensor operations (differentiable in x0), the surface
//!   weighting of a TSDF error;
//! - [`weights`]: the model folder (JSON config + safetensors) and [`ShapeModel`].

pub mod attention;
pub mod coarse_fit;
pub mod codec;
pub mod config;
pub mod detail;
pub mod embedding;
pub mod encoder;
mod fit_ops;
pub mod flops;
pub mod generate;
pub mod prior;
pub mod resblock;
pub mod sampler_defaults;
pub mod sketch;
pub mod tensor_decode;
pub mod unet;
pub mod weights;

pub use config::{DetailConfig, EncoderConfig, SketchConfig, UNetConfig};
pub use detail::DetailDecoder;
pub use encoder::Encoder;
pub use sketch::Sketch;
pub use unet::{FeatureCut, UNet};
pub use weights::{ModelConfig, ShapeModel};
