//! The CNS-Edit engine: everything that is not UI.
//!
//! - [`geometry`]: meshes, import/export, the canonical frame, TSDF volumes, surface extraction.
//! - [`allocator`]: the process's heap tuned for the neural passes' large, short-lived tensors.
//! - [`threads`]: candle's element-wise thread pool kept out of the kernels' way.
//! - [`cns`]: the coupled optimisation of x_t and/or z against feature targets (the edits' core).
//! - [`edit`]: whole edits on a trained model: encode, decode, apply operations; latent files.
//! - [`ops`]: the editing operators (copy, delete, resize, rotate, cut-paste) as feature targets.
//! - [`nn`]: neural network layers candle lacks (3D convolution with backward, norms, resampling).
//! - [`data`]: training datasets (binvox benches, npy chairs), caches and splits.
//! - [`diffusion`]: noise schedules, DDPM/DDIM steps and inversion.
//! - [`model`]: the z-conditioned U-Net, encoder and detail decoder.
//! - [`measure`]: the one occupancy test and IoU, Chamfer distance, the edit-quality measures.
//! - [`eval`]: the edit benchmark: suites, baselines and report tables.
//! - [`strict`]: strict JSON reading (unknown fields named, with the nearest known one).
//! - [`train`]: the training loop, optimiser, EMA and checkpoints.
//! - [`wavelet`]: separable 3D discrete wavelet transforms (bior6.8, Haar).
//! - [`worker`]: the engine thread: jobs in, progress/done/failed events out, cancel, panics caught.
//!
//! The engine never depends on egui or eframe; the app talks to it through plain data.

pub mod allocator;
pub mod cns;
pub mod data;
pub mod diffusion;
pub mod edit;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod measure;
pub mod model;
pub mod nn;
pub mod ops;
pub mod strict;
pub mod threads;
pub mod train;
pub mod wavelet;
pub mod worker;

pub use candle_core;
pub use error::{Error, Result};
