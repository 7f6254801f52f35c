//! The CNS-Edit engine: everything that is not UI.
//!
//! - [`geometry`]: meshes, import/export, the canonical frame, TSDF volumes, surface extraction.
//! - [`wavelet`]: separable 3D discrete wavelet transforms (bior6.8, Haar).
//!
//! The engine never depends on egui or eframe; the app talks to it through plain data.

pub mod error;
pub mod geometry;
pub mod wavelet;

pub use error::{Error, Result};
