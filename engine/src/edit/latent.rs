//! A shape's place in the model's spaces, saved as a `.cnslatent` file so edits chain: the
//! code z, the partially noised coarse volume x_t the edits decode from, its timestep and the
//! seed that made it, and (since version 2, optional) the document's exact TSDF, so that a
//! reopened shape is the one the user saw, not the model's reconstruction of it.
//!
//! The file is JSON (`{"format": "cns-latent", "version": 2, ...}`), written atomically; f32
//! values round-trip exactly (the exact TSDF as its little-endian f32 bytes, deflated and
//! base64-encoded: `{"n": 128, "encoding": "f32le-deflate-base64", "data": "..."}`).
//! Loading checks the header and that every length agrees, so a truncated, corrupt or foreign
//! file is an error naming the file and field, never a panic.

use std::io::{Read, Write};
use std::path::Path;

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::geometry::Volume;
use crate::geometry::atomic::write_atomic;
use crate::geometry::frame::CanonicalFrame;
use crate::model::weights::ModelIdentity;
use crate::{Error, Result};

/// The file extension of saved latents (without the dot).
pub const LATENT_EXTENSION: &str = "cnslatent";

/// The `format` field of a latent file.
const FORMAT: &str = "cns-latent";

/// The latent file version this build writes (it reads 1 and 2; 1 has no exact TSDF).
pub const LATENT_VERSION: u32 = 2;

/// The `encoding` of a saved exact TSDF.
const EXACT_ENCODING: &str = "f32le-deflate-base64";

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
    /// The model that made it, when known (latents written before this field have none).
    pub model: Option<ModelIdentity>,
}

/// The on-disk form.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    exact: Option<ExactFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model: Option<ModelIdentity>,
}

/// The on-disk form of the exact TSDF.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExactFile {
    n: usize,
    encoding: String,
    data: String,
}

impl ExactFile {
    fn encode(volume: &Volume) -> Result<Self> {
        let mut encoder =
            flate2::write::DeflateEncoder::new(Vec::new(), flate2::Compression::fast());
        for v in &volume.data {
            encoder
                .write_all(&v.to_le_bytes())
                .map_err(|e| Error::Invalid(format!("latent: compressing the TSDF: {e}")))?;
        }
        let bytes = encoder
            .finish()
            .map_err(|e| Error::Invalid(format!("latent: compressing the TSDF: {e}")))?;
        Ok(Self {
            n: volume.n,
            encoding: EXACT_ENCODING.into(),
            data: base64::encode(bytes),
        })
    }

    fn decode(&self) -> std::result::Result<Volume, String> {
        if self.encoding != EXACT_ENCODING {
            return Err(format!(
                "field `exact.encoding`: {:?}, expected {EXACT_ENCODING:?}",
                self.encoding
            ));
        }
        if self.n == 0 || self.n > 1024 {
            return Err(format!("field `exact.n`: {} is not a grid size", self.n));
        }
        let packed = base64::decode(&self.data).map_err(|e| format!("field `exact.data`: {e}"))?;
        let cells = self.n * self.n * self.n;
        let mut bytes = Vec::with_capacity(cells * 4);
        flate2::read::DeflateDecoder::new(&packed[..])
            .take(cells as u64 * 4 + 1)
            .read_to_end(&mut bytes)
            .map_err(|e| format!("field `exact.data`: {e}"))?;
        if bytes.len() != cells * 4 {
            return Err(format!(
                "field `exact.data`: {} bytes, a {}^3 TSDF needs {}",
                bytes.len(),
                self.n,
                cells * 4
            ));
        }
        let data: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if !data.iter().all(|v| v.is_finite()) {
            return Err("field `exact.data`: non-finite values".into());
        }
        Ok(Volume { n: self.n, data })
    }
}

impl ShapeLatent {
    /// Checks that the lengths agree and every value is finite.
    pub fn validate(&self) -> Result<()> {
        let expected = self
            .x_t_dims
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .unwrap_or(0);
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
        self.save_shape(None, path, overwrite)
    }

    /// Writes the latent with the document's exact TSDF `exact` (when given) to `path`
    /// atomically; refuses to replace a file unless `overwrite`.
    pub fn save_shape(&self, exact: Option<&Volume>, path: &Path, overwrite: bool) -> Result<()> {
        let bytes = self.encode(exact, path)?;
        write_atomic(path, overwrite, |w| w.write_all(&bytes))
    }

    /// The bytes [`Self::save_shape`] writes (`path` names the file in errors), for writes
    /// that commit the latent together with its mesh
    /// ([`write_pair`](crate::geometry::atomic::write_pair)).
    pub fn encode(&self, exact: Option<&Volume>, path: &Path) -> Result<Vec<u8>> {
        self.validate()?;
        let exact = exact.map(ExactFile::encode).transpose()?;
        let file = LatentFile {
            format: FORMAT.into(),
            version: LATENT_VERSION,
            t: self.t,
            seed: self.seed,
            x_t_dims: self.x_t_dims,
            z: self.z.clone(),
            x_t: self.x_t.clone(),
            frame: self.frame,
            exact,
            model: self.model.clone(),
        };
        serde_json::to_vec(&file)
            .map_err(|e| Error::Invalid(format!("{}: latent: {e}", path.display())))
    }

    /// Reads a latent written by [`Self::save`] (an exact TSDF in it is checked, not kept).
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_shape(path).map(|(latent, _)| latent)
    }

    /// Reads a latent and the exact TSDF saved with it, if any.
    pub fn load_shape(path: &Path) -> Result<(Self, Option<Volume>)> {
        // A paired write (mesh + latent) that a kill interrupted is completed first.
        if let Some(dir) = path.parent() {
            crate::geometry::atomic::recover(if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            });
        }
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::parse_shape(path, &bytes)
    }

    /// Parses the bytes of a latent file (`path` names it in errors): the latent and the exact
    /// TSDF saved with it, if any.
    pub fn parse_shape(path: &Path, bytes: &[u8]) -> Result<(Self, Option<Volume>)> {
        let file: LatentFile = crate::strict::from_slice(bytes)
            .map_err(|e| Error::import(path, format!("not a .{LATENT_EXTENSION} file: {e}")))?;
        if file.format != FORMAT {
            return Err(Error::import(
                path,
                format!("format {:?}, expected {FORMAT:?}", file.format),
            ));
        }
        if !(1..=LATENT_VERSION).contains(&file.version) {
            return Err(Error::import(
                path,
                format!(
                    "latent version {} (this build reads 1 to {LATENT_VERSION})",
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
            model: file.model,
        };
        latent
            .validate()
            .map_err(|e| Error::import(path, e.to_string()))?;
        let exact = file
            .exact
            .as_ref()
            .map(ExactFile::decode)
            .transpose()
            .map_err(|e| Error::import(path, e))?;
        Ok((latent, exact))
    }

    /// `(z [1, z_dim], x_t [1, c, s, s, s])` on `device`.
    pub fn to_tensors(&self, device: &Device) -> Result<(Tensor, Tensor)> {
        self.validate()?;
        let c = |e: candle_core::Error| Error::from_candle("latent tensors", e);
        let z = Tensor::from_vec(self.z.clone(), (1, self.z.len()), device).map_err(c)?;
        let x_t = Tensor::from_vec(self.x_t.clone(), self.x_t_dims.to_vec(), device).map_err(c)?;
        Ok((z, x_t))
    }

    /// A latent from tensors `z` (`[1, z_dim]`) and `x_t` (`[1, c, s, s, s]`).
    pub fn from_tensors(z: &Tensor, x_t: &Tensor, t: usize, seed: u64) -> Result<Self> {
        let c = |e: candle_core::Error| Error::from_candle("latent tensors", e);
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
            model: None,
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
            model: Some(ModelIdentity {
                category: "bench".into(),
                config_crc32: "0123abcd".into(),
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
        assert_eq!(back.model, None, "nor a model");
        assert_eq!(
            ShapeLatent {
                frame: latent.frame,
                model: latent.model.clone(),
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
    fn the_exact_tsdf_round_trips_bit_for_bit_and_bad_ones_are_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("exact.cnslatent");
        let exact = Volume::from_fn(8, |i, j, k| {
            ((i * 64 + j * 8 + k) as f32 * 0.37).sin() * 0.1
        });
        sample()
            .save_shape(Some(&exact), &path, false)
            .expect("saves");
        let (latent, back) = ShapeLatent::load_shape(&path).expect("loads");
        assert_eq!(latent, sample());
        let back = back.expect("the exact TSDF");
        assert_eq!(back.n, 8);
        assert!(
            back.data
                .iter()
                .zip(&exact.data)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        // A plain latent has none; a wrong size or encoding names the field.
        sample().save(&path).expect("saves");
        assert!(ShapeLatent::load_shape(&path).expect("loads").1.is_none());
        sample()
            .save_shape(Some(&exact), &path, true)
            .expect("saves");
        let text = std::fs::read_to_string(&path).expect("read");
        std::fs::write(&path, text.replace("\"n\":8", "\"n\":9")).expect("write");
        let err = ShapeLatent::load_shape(&path).expect_err("wrong size");
        assert!(err.to_string().contains("exact.data"), "{err}");
        assert!(err.to_string().contains("exact.cnslatent"), "{err}");
        std::fs::write(&path, text.replace(EXACT_ENCODING, "raw")).expect("write");
        let err = ShapeLatent::load_shape(&path).expect_err("encoding");
        assert!(err.to_string().contains("exact.encoding"), "{err}");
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
