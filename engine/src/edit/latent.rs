//! A shape's place in the model's spaces, saved as a `.cnslatent` file so edits chain: the
//! code z, the partially noised coarse volume x_t the edits decode from, its timestep and the
//! seed that made it.
//!
//! The file is JSON (`{"format": "cns-latent", "version": 1, ...}`), written atomically; f32
//! values round-trip exactly. Loading checks the header and that every length agrees, so a
//! truncated, corrupt or foreign file is an error naming the file, never a panic.

use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::geometry::atomic::write_atomic;
use crate::geometry::frame::CanonicalFrame;
use crate::{Error, Result};

/// The file extension of saved latents (without the dot).
pub const LATENT_EXTENSION: &str = "cnslatent";

/// The `format` field of a latent file.
const FORMAT: &str = "cns-latent";

/// The latent file version this build reads and writes.
pub const LATENT_VERSION: u32 = 1;

/// A shape in the model's spaces.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeLatent {
    /// The code z (`z_dim` values).
    pub z: Vec<f32>,
    /// The partially noised coarse volume x_t, row-major in `x_t_dims`.
    pub x_t: Vec<f32>,
    /// The shape of x_t: `[1, channels, s, s, s]`.
    pub x_t_dims: [usize; 5],
    /// The diffusion timestep of x_t.
    pub t: usize,
    /// The seed of the noise that made x_t (forward noising), recorded for reproducibility.
    pub seed: u64,
    /// The frame of the file the shape came from (canonical -> its coordinates), when known:
    /// meshes made from this latent can be written back where the input was.
    pub frame: Option<CanonicalFrame>,
}

/// The on-disk form.
#[derive(Serialize, Deserialize)]
struct LatentFile {
    format: String,
    version: u32,
    t: usize,
    seed: u64,
    x_t_dims: [usize; 5],
    z: Vec<f32>,
    x_t: Vec<f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    frame: Option<CanonicalFrame>,
}

impl ShapeLatent {
    /// Checks that the lengths agree and every value is finite.
    pub fn validate(&self) -> Result<()> {
        let expected: usize = self.x_t_dims.iter().product();
        if self.x_t_dims[0] != 1 || expected == 0 {
            return Err(Error::Invalid(format!(
                "latent: x_t dims {:?} must be [1, c, s, s, s] and non-empty",
                self.x_t_dims
            )));
        }
        if self.x_t.len() != expected {
            return Err(Error::Invalid(format!(
                "latent: x_t has {} values, its dims {:?} need {expected}",
                self.x_t.len(),
                self.x_t_dims
            )));
        }
        if self.z.is_empty() {
            return Err(Error::Invalid("latent: z is empty".into()));
        }
        if !self.z.iter().chain(&self.x_t).all(|v| v.is_finite()) {
            return Err(Error::Invalid("latent: non-finite values".into()));
        }
        if let Some(f) = &self.frame
            && !(f.center.is_finite() && f.scale.is_finite() && f.scale > 0.0)
        {
            return Err(Error::Invalid(format!(
                "latent: bad frame (centre {:?}, scale {})",
                f.center, f.scale
            )));
        }
        Ok(())
    }

    /// Writes the latent to `path` atomically, replacing an existing file (the UI's save
    /// dialog asks first); see [`Self::save_with`] to refuse instead.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.save_with(path, true)
    }

    /// Writes the latent to `path` atomically; refuses to replace a file unless `overwrite`
    /// ([`Error::Exists`]).
    pub fn save_with(&self, path: &Path, overwrite: bool) -> Result<()> {
        self.validate()?;
        let file = LatentFile {
            format: FORMAT.into(),
            version: LATENT_VERSION,
            t: self.t,
            seed: self.seed,
            x_t_dims: self.x_t_dims,
            z: self.z.clone(),
            x_t: self.x_t.clone(),
            frame: self.frame,
        };
        let json = serde_json::to_vec(&file)
            .map_err(|e| Error::Invalid(format!("{}: latent: {e}", path.display())))?;
        write_atomic(path, overwrite, |w| w.write_all(&json))
    }

    /// Reads a latent written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let file: LatentFile = serde_json::from_slice(&bytes)
            .map_err(|e| Error::import(path, format!("not a .{LATENT_EXTENSION} file: {e}")))?;
        if file.format != FORMAT {
            return Err(Error::import(
                path,
                format!("format {:?}, expected {FORMAT:?}", file.format),
            ));
        }
        if file.version != LATENT_VERSION {
            return Err(Error::import(
                path,
                format!(
                    "latent version {} (this build reads {LATENT_VERSION})",
                    file.version
                ),
            ));
        }
        let latent = Self {
            z: file.z,
            x_t: file.x_t,
            x_t_dims: file.x_t_dims,
            t: file.t,
            seed: file.seed,
            frame: file.frame,
        };
        latent
            .validate()
            .map_err(|e| Error::import(path, e.to_string()))?;
        Ok(latent)
    }

    /// `(z [1, z_dim], x_t [1, c, s, s, s])` on `device`.
    pub fn to_tensors(&self, device: &Device) -> Result<(Tensor, Tensor)> {
        self.validate()?;
        let c = |e: candle_core::Error| Error::Invalid(format!("latent tensors: {e}"));
        let z = Tensor::from_vec(self.z.clone(), (1, self.z.len()), device).map_err(c)?;
        let x_t = Tensor::from_vec(self.x_t.clone(), self.x_t_dims.to_vec(), device).map_err(c)?;
        Ok((z, x_t))
    }

    /// A latent from tensors `z` (`[1, z_dim]`) and `x_t` (`[1, c, s, s, s]`).
    pub fn from_tensors(z: &Tensor, x_t: &Tensor, t: usize, seed: u64) -> Result<Self> {
        let c = |e: candle_core::Error| Error::Invalid(format!("latent tensors: {e}"));
        let (b, ch, s0, s1, s2) = x_t.dims5().map_err(c)?;
        let latent = Self {
            z: z.flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(c)?,
            x_t: x_t
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(c)?,
            x_t_dims: [b, ch, s0, s1, s2],
            t,
            seed,
            frame: None,
        };
        latent.validate()?;
        Ok(latent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ShapeLatent {
        ShapeLatent {
            z: (0..8).map(|i| i as f32 * 0.37 - 1.1).collect(),
            x_t: (0..2 * 27).map(|i| (i as f32).sin() / 3.0).collect(),
            x_t_dims: [1, 2, 3, 3, 3],
            t: 200,
            seed: 42,
            frame: Some(CanonicalFrame {
                center: glam::Vec3::new(1.0, -2.0, 0.5),
                scale: 0.25,
            }),
        }
    }

    #[test]
    fn round_trips_exactly_and_refuses_overwrite() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("a.cnslatent");
        let latent = sample();
        latent.save_with(&path, false).expect("saves");
        assert_eq!(ShapeLatent::load(&path).expect("loads"), latent);
        assert!(matches!(
            latent.save_with(&path, false),
            Err(Error::Exists { .. })
        ));
        latent.save(&path).expect("overwrites");
        let (z, x_t) = latent.to_tensors(&Device::Cpu).expect("tensors");
        assert_eq!(z.dims(), &[1, 8]);
        assert_eq!(x_t.dims(), &[1, 2, 3, 3, 3]);
        let back = ShapeLatent::from_tensors(&z, &x_t, 200, 42).expect("back");
        assert_eq!(back.frame, None, "tensors carry no frame");
        assert_eq!(
            ShapeLatent {
                frame: latent.frame,
                ..back
            },
            latent
        );
        // A file without a frame (as the shipped latents are) loads with none; a bad frame is
        // an error.
        let plain = ShapeLatent {
            frame: None,
            ..latent.clone()
        };
        plain.save(&path).expect("saves");
        assert!(
            !std::fs::read_to_string(&path)
                .expect("read")
                .contains("frame")
        );
        assert_eq!(ShapeLatent::load(&path).expect("loads").frame, None);
        let bad = ShapeLatent {
            frame: Some(CanonicalFrame {
                center: glam::Vec3::ZERO,
                scale: 0.0,
            }),
            ..latent
        };
        assert!(bad.save(&path).is_err());
    }

    #[test]
    fn corrupt_and_mismatched_files_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("b.cnslatent");
        sample().save(&path).expect("saves");
        let bytes = std::fs::read(&path).expect("read");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncate");
        let err = ShapeLatent::load(&path).expect_err("truncated");
        assert!(err.to_string().contains("b.cnslatent"), "{err}");
        // Lengths that disagree with the dims.
        let mut text = String::from_utf8(bytes).expect("utf8");
        text = text.replace("[1,2,3,3,3]", "[1,2,3,3,4]");
        std::fs::write(&path, &text).expect("write");
        let err = ShapeLatent::load(&path).expect_err("mismatch");
        assert!(err.to_string().contains("need 72"), "{err}");
        // Another JSON file.
        std::fs::write(&path, br#"{"format":"other","version":1,"t":1,"seed":0,"x_t_dims":[1,1,1,1,1],"z":[1],"x_t":[1]}"#)
            .expect("write");
        let err = ShapeLatent::load(&path).expect_err("foreign");
        assert!(err.to_string().contains("format"), "{err}");
        assert!(ShapeLatent::load(&dir.path().join("missing.cnslatent")).is_err());
    }
}
