//! Model files: `config.json` (architecture, representation, schedule, training record) and
//! `model.safetensors` (all tensors, f16 or f32), loaded together into a [`ShapeModel`].
//!
//! Loaded weights are constants (not `Var`s), so an edit's backward pass computes gradients
//! for z only. Missing or mis-shaped tensors are errors naming the tensor; truncated or
//! corrupt files are errors, never panics.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::config::{DetailConfig, EncoderConfig, SketchConfig, UNetConfig};
use super::{DetailDecoder, Encoder, Sketch, UNet};
use crate::data::representation::Normalization;
use crate::diffusion::ScheduleConfig;
use crate::{Error, Result};

/// Version of the model file format this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// File name of the JSON config inside a model folder.
pub const CONFIG_FILE: &str = "config.json";

/// File name of the weights inside a model folder.
pub const WEIGHTS_FILE: &str = "model.safetensors";

pub use crate::data::representation::RepresentationConfig;

/// Which model made a latent: its category and a checksum of its whole configuration (the
/// architecture, the normalisation and the training record, so two runs of one architecture
/// differ too). A latent only decodes with the model it was made by.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelIdentity {
    /// The model's shape category.
    pub category: String,
    /// CRC-32 of the configuration's JSON, in hex.
    pub config_crc32: String,
}

impl std::fmt::Display for ModelIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "the {} model {}", self.category, self.config_crc32)
    }
}

impl ModelConfig {
    /// Checks every part of the configuration before a network is built from it, naming the
    /// field: the representation (levels, resolution, truncation), the U-Net, the encoder and
    /// detail decoder widths against their group norms, the schedule, and the normalisation
    /// statistics' channel counts.
    pub fn validate(&self) -> Result<()> {
        let bad = |msg: String| Err(Error::Invalid(msg));
        let rep = &self.representation;
        if !(rep.truncation.is_finite() && rep.truncation > 0.0) {
            return bad(format!(
                "field `representation.truncation`: {} must be positive",
                rep.truncation
            ));
        }
        if rep.resolution > 1024 {
            return bad(format!(
                "field `representation.resolution`: {} is over 1024",
                rep.resolution
            ));
        }
        let layout = crate::data::representation::ShapeLayout::new(rep)
            .map_err(|e| Error::Invalid(format!("field `representation`: {e}")))?;
        self.unet
            .validate()
            .map_err(|e| Error::Invalid(format!("field `unet`: {e}")))?;
        let e = &self.encoder;
        if e.in_channels == 0 || e.model_channels == 0 || e.channel_mult.is_empty() || e.z_dim == 0
        {
            return bad("field `encoder`: needs channels, z and at least one level".into());
        }
        if e.groups == 0
            || e.channel_mult
                .iter()
                .any(|m| !(m * e.model_channels).is_multiple_of(e.groups))
        {
            return bad(format!(
                "field `encoder.groups`: {} must divide every width",
                e.groups
            ));
        }
        if e.z_dim != self.unet.z_dim {
            return bad(format!(
                "field `encoder.z_dim`: {} but the U-Net's is {}",
                e.z_dim, self.unet.z_dim
            ));
        }
        let d = &self.detail;
        if d.in_channels == 0 || d.out_channels == 0 || d.model_channels == 0 {
            return bad("field `detail`: needs channels".into());
        }
        if d.groups == 0 || !d.model_channels.is_multiple_of(d.groups) {
            return bad(format!(
                "field `detail.groups`: {} must divide the width {}",
                d.groups, d.model_channels
            ));
        }
        self.schedule
            .validate()
            .map_err(|e| Error::Invalid(format!("field `schedule`: {e}")))?;
        if let Some(sketch) = &self.sketch {
            let size = rep.resolution >> rep.levels;
            sketch.validate(
                self.unet.in_channels,
                size,
                self.schedule.num_train_timesteps,
            )?;
            if sketch.z_dim != self.unet.z_dim {
                return bad(format!(
                    "field `sketch.z_dim`: {} but the U-Net's is {}",
                    sketch.z_dim, self.unet.z_dim
                ));
            }
        }
        let norms = self.coarse_norm.iter().map(|n| ("coarse_norm", n));
        for (field, norm) in norms.chain(self.fine_norm.iter().map(|n| ("fine_norm", n))) {
            if norm.mean.len() != norm.std.len()
                || !norm.mean.iter().chain(&norm.std).all(|v| v.is_finite())
                || norm.std.iter().any(|&s| s <= 0.0)
            {
                return bad(format!(
                    "field `{field}`: {} means and {} standard deviations, which must pair up, \
                     be finite and (the deviations) positive",
                    norm.mean.len(),
                    norm.std.len()
                ));
            }
        }
        if self.fine_norm.len() > layout.fine_sizes.len() {
            return bad(format!(
                "field `fine_norm`: {} levels, the representation has {} finer levels",
                self.fine_norm.len(),
                layout.fine_sizes.len()
            ));
        }
        Ok(())
    }

    /// The identity latents made with this configuration record.
    pub fn identity(&self) -> ModelIdentity {
        let json = serde_json::to_vec(self).unwrap_or_default();
        ModelIdentity {
            category: self.category.clone(),
            config_crc32: format!("{:08x}", crc32fast::hash(&json)),
        }
    }
}

/// Everything that describes a model folder, stored as its `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// File format version ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// Shape category the model was trained on (e.g. "bench").
    pub category: String,
    /// The shape representation.
    pub representation: RepresentationConfig,
    /// The diffusion U-Net.
    pub unet: UNetConfig,
    /// The encoder.
    pub encoder: EncoderConfig,
    /// The detail decoder.
    pub detail: DetailConfig,
    /// The noise schedule.
    pub schedule: ScheduleConfig,
    /// The sketch that starts the sampler (`None`: it starts from pure noise). Left out of
    /// the JSON when absent, so a model without one keeps its identity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sketch: Option<SketchConfig>,
    /// Per-channel statistics of the diffused coarse volume on the training data (the model
    /// works on normalised values); `None` until a dataset sets them.
    #[serde(default)]
    pub coarse_norm: Option<Normalization>,
    /// Statistics of each finer detail level (the detail decoder's targets).
    #[serde(default)]
    pub fine_norm: Vec<Normalization>,
    /// Free-form record of the training run (data, steps, wall time, metrics).
    #[serde(default)]
    pub training: serde_json::Value,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            format_version: FORMAT_VERSION,
            category: "bench".into(),
            representation: RepresentationConfig::default(),
            unet: UNetConfig::default(),
            encoder: EncoderConfig::default(),
            detail: DetailConfig::default(),
            schedule: ScheduleConfig::default(),
            sketch: None,
            coarse_norm: None,
            fine_norm: Vec::new(),
            training: serde_json::Value::Null,
        }
    }
}

impl ModelConfig {
    /// A tiny model (every network width 8, two levels) for tests of the mechanics.
    pub fn tiny(in_channels: usize, z_dim: usize) -> Self {
        Self {
            unet: UNetConfig::tiny(in_channels, z_dim),
            encoder: EncoderConfig {
                in_channels,
                model_channels: 8,
                channel_mult: vec![1, 2],
                z_dim,
                groups: 4,
            },
            detail: DetailConfig {
                model_channels: 8,
                num_res_blocks: 1,
                groups: 4,
                ..DetailConfig::default()
            },
            ..Self::default()
        }
    }
}

/// The networks of a model, built from one set of tensors.
#[derive(Clone, Debug)]
pub struct ShapeModel {
    /// The configuration they were built with.
    pub config: ModelConfig,
    /// The diffusion U-Net (tensor prefix `unet`).
    pub unet: UNet,
    /// The encoder (tensor prefix `encoder`).
    pub encoder: Encoder,
    /// The detail decoder (tensor prefix `detail`).
    pub detail: DetailDecoder,
    /// The sketch, when the config has one (tensor prefix `sketch`).
    pub sketch: Option<Sketch>,
}

fn candle_err(path: &Path, e: candle_core::Error) -> Error {
    Error::import(path, format!("model weights: {e}"))
}

impl ShapeModel {
    /// Builds the networks from `vb` (a `VarMap` for training, loaded tensors for use).
    pub fn from_var_builder(vb: VarBuilder, config: ModelConfig) -> candle_core::Result<Self> {
        let unet = UNet::new(vb.pp("unet"), &config.unet)?;
        let encoder = Encoder::new(vb.pp("encoder"), &config.encoder)?;
        let detail = DetailDecoder::new(vb.pp("detail"), &config.detail)?;
        let sketch = match &config.sketch {
            Some(cfg) => {
                let rep = &config.representation;
                Some(Sketch::new(
                    vb.pp("sketch"),
                    cfg,
                    rep.resolution >> rep.levels,
                )?)
            }
            None => None,
        };
        Ok(Self {
            config,
            unet,
            encoder,
            detail,
            sketch,
        })
    }

    /// Loads `config.json` and `model.safetensors` from `dir`, as f32 constants on `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let config = load_config(dir)?;
        let path = dir.join(WEIGHTS_FILE);
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, device)
            .map_err(|e| candle_err(&path, e))?;
        Self::from_var_builder(vb, config).map_err(|e| candle_err(&path, e))
    }
}

/// Reads and checks a model folder's `config.json`.
pub fn load_config(dir: &Path) -> Result<ModelConfig> {
    let path = dir.join(CONFIG_FILE);
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
    parse_config(&path, &bytes)
}

/// Parses and checks the bytes of a model's `config.json` (`path` names it in errors): a
/// field the format does not know is refused with the nearest known one.
pub fn parse_config(path: &Path, bytes: &[u8]) -> Result<ModelConfig> {
    let config: ModelConfig = crate::strict::from_slice(bytes)
        .map_err(|e| Error::import(path, format!("model config: {e}")))?;
    if config.format_version != FORMAT_VERSION {
        return Err(Error::import(
            path,
            format!(
                "model format version {} (this build reads {FORMAT_VERSION})",
                config.format_version
            ),
        ));
    }
    config
        .validate()
        .map_err(|e| Error::import(path, e.to_string()))?;
    Ok(config)
}

/// Writes a model folder: `config.json` and `model.safetensors` with every tensor of
/// `tensors` stored as `dtype` (F16 halves the size). Both files are written atomically.
pub fn save(
    dir: &Path,
    config: &ModelConfig,
    tensors: &HashMap<String, Tensor>,
    dtype: DType,
    overwrite: bool,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let weights = dir.join(WEIGHTS_FILE);
    let converted = tensors
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.to_dtype(dtype)?)))
        .collect::<candle_core::Result<HashMap<String, Tensor>>>()
        .map_err(|e| candle_err(&weights, e))?;
    let tmp: PathBuf = dir.join(format!(".{WEIGHTS_FILE}.tmp"));
    candle_core::safetensors::save(&converted, &tmp).map_err(|e| candle_err(&weights, e))?;
    let bytes = std::fs::read(&tmp).map_err(|e| Error::io(&tmp, e));
    let _ = std::fs::remove_file(&tmp);
    let bytes = bytes?;
    crate::geometry::atomic::write_atomic(&weights, overwrite, |w| w.write_all(&bytes))?;
    let json = serde_json::to_string_pretty(config)
        .map_err(|e| Error::Invalid(format!("model config: {e}")))?;
    crate::geometry::atomic::write_atomic(&dir.join(CONFIG_FILE), overwrite, |w| {
        w.write_all(json.as_bytes())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarMap;

    fn tiny_config() -> ModelConfig {
        ModelConfig::tiny(1, 4)
    }

    /// A config.json is read strictly: a misspelt field is named with the nearest known one,
    /// a bad value with its field, and every error names the file.
    #[test]
    fn configs_are_read_strictly_and_errors_name_file_and_field() {
        let path = Path::new("models/x/config.json");
        let good = serde_json::to_value(ModelConfig::default()).expect("json");
        assert!(parse_config(path, good.to_string().as_bytes()).is_ok());
        let mut misspelt = good.clone();
        let rep = misspelt["representation"].take();
        misspelt
            .as_object_mut()
            .expect("object")
            .remove("representation");
        misspelt["represntation"] = rep;
        let e = parse_config(path, misspelt.to_string().as_bytes())
            .expect_err("unknown field")
            .to_string();
        assert!(e.starts_with("models/x/config.json: "), "{e}");
        assert!(e.contains("did you mean `representation`?"), "{e}");
        let mut nested = good.clone();
        nested["unet"]["grups"] = 4.into();
        let e = parse_config(path, nested.to_string().as_bytes())
            .expect_err("nested")
            .to_string();
        assert!(e.contains("did you mean `groups`?"), "{e}");
        let cases: [(&str, serde_json::Value, &str); 4] = [
            (
                "encoder",
                serde_json::json!({"groups": 7}),
                "field `encoder.groups`",
            ),
            (
                "detail",
                serde_json::json!({"groups": 0}),
                "field `detail.groups`",
            ),
            (
                "representation",
                serde_json::json!({"truncation": -1.0}),
                "truncation",
            ),
            (
                "schedule",
                serde_json::json!({"beta_end": 2.0}),
                "field `schedule`",
            ),
        ];
        for (part, change, expected) in cases {
            let mut bad = good.clone();
            for (k, v) in change.as_object().expect("object") {
                bad[part][k] = v.clone();
            }
            let e = parse_config(path, bad.to_string().as_bytes())
                .expect_err(part)
                .to_string();
            assert!(e.starts_with("models/x/config.json: "), "{e}");
            assert!(e.contains(expected), "{part}: {e}");
        }
    }

    /// A model without a sketch writes no `sketch` field (its identity, which latents record,
    /// is what it was before sketches existed); one with a sketch round-trips, and a sketch
    /// that does not fit the model is refused naming the field.
    #[test]
    fn the_sketch_is_optional_and_checked() {
        let path = Path::new("models/x/config.json");
        let plain = serde_json::to_value(ModelConfig::default()).expect("json");
        assert!(plain.get("sketch").is_none(), "{plain}");
        let with = ModelConfig {
            sketch: Some(SketchConfig::default()),
            ..ModelConfig::default()
        };
        let json = serde_json::to_string(&with).expect("json");
        assert_eq!(parse_config(path, json.as_bytes()).expect("parses"), with);
        assert_ne!(with.identity(), ModelConfig::default().identity());
        for (change, expected) in [
            (serde_json::json!({"z_dim": 12}), "field `sketch.z_dim`"),
            (
                serde_json::json!({"out_channels": 1}),
                "field `sketch.out_channels`",
            ),
            (
                serde_json::json!({"channel_mult": [4, 0]}),
                "field `sketch.channel_mult`",
            ),
            (
                serde_json::json!({"start_t": 5000}),
                "field `sketch.start_t`",
            ),
            (serde_json::json!({"starts": 5}), "did you mean"),
        ] {
            let mut bad = serde_json::to_value(&with).expect("json");
            for (k, v) in change.as_object().expect("object") {
                bad["sketch"][k] = v.clone();
            }
            let e = parse_config(path, bad.to_string().as_bytes())
                .expect_err(expected)
                .to_string();
            assert!(e.starts_with("models/x/config.json: "), "{e}");
            assert!(e.contains(expected), "{e}");
        }
    }

    fn trained_tensors(cfg: &ModelConfig) -> HashMap<String, Tensor> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        ShapeModel::from_var_builder(vb, cfg.clone()).expect("builds");
        let data = varmap.data().lock().expect("lock");
        data.iter()
            .map(|(k, v)| {
                let t = v.as_tensor().randn_like(0.0, 0.1).expect("noise");
                (k.clone(), t)
            })
            .collect()
    }

    #[test]
    fn save_load_round_trip_and_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = tiny_config();
        let tensors = trained_tensors(&cfg);
        save(dir.path(), &cfg, &tensors, DType::F32, false).expect("saves");
        let model = ShapeModel::load(dir.path(), &Device::Cpu).expect("loads");
        assert_eq!(model.config, cfg);
        // The loaded U-Net computes with the saved values.
        let x = Tensor::ones((1, 1, 4, 4, 4), DType::F32, &Device::Cpu).expect("x");
        let t = Tensor::new(&[5f32], &Device::Cpu).expect("t");
        let z = Tensor::ones((1, 4), DType::F32, &Device::Cpu).expect("z");
        let eps = model.unet.forward(&x, &t, &z).expect("forward");
        let norm = eps
            .abs()
            .expect("abs")
            .sum_all()
            .expect("s")
            .to_scalar::<f32>()
            .expect("f");
        assert!(norm > 0.0);
        // No silent overwrite.
        assert!(save(dir.path(), &cfg, &tensors, DType::F32, false).is_err());

        // A missing tensor is named.
        let mut missing = tensors.clone();
        let name = "unet.out.2.weight".to_string();
        missing.remove(&name);
        save(dir.path(), &cfg, &missing, DType::F32, true).expect("saves");
        let err = ShapeModel::load(dir.path(), &Device::Cpu).expect_err("missing tensor");
        assert!(err.to_string().contains(&name), "{err}");

        // A mis-shaped tensor is named.
        let mut wrong = tensors.clone();
        let name = "encoder.head.weight".to_string();
        wrong.insert(
            name.clone(),
            Tensor::zeros((3, 3), DType::F32, &Device::Cpu).expect("t"),
        );
        save(dir.path(), &cfg, &wrong, DType::F32, true).expect("saves");
        let err = ShapeModel::load(dir.path(), &Device::Cpu).expect_err("wrong shape");
        assert!(err.to_string().contains(&name), "{err}");

        // Truncated and corrupt files are errors.
        save(dir.path(), &cfg, &tensors, DType::F16, true).expect("saves f16");
        ShapeModel::load(dir.path(), &Device::Cpu).expect("f16 loads");
        let path = dir.path().join(WEIGHTS_FILE);
        let bytes = std::fs::read(&path).expect("read");
        std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("truncate");
        assert!(ShapeModel::load(dir.path(), &Device::Cpu).is_err());
        std::fs::write(&path, b"not a safetensors file at all").expect("corrupt");
        assert!(ShapeModel::load(dir.path(), &Device::Cpu).is_err());
        std::fs::write(dir.path().join(CONFIG_FILE), b"{").expect("corrupt config");
        assert!(ShapeModel::load(dir.path(), &Device::Cpu).is_err());
    }
}
