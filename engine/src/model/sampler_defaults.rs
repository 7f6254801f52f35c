//! A model folder's sampler defaults (`sampler.json`, optional): the settings that `cns-edit
//! sample` and `eval-samples` take where their flags are not given. What draws the best
//! samples differs between models (the DDPM posterior's noise and code guidance help the bench
//! model; the noise does not help the chair model: both TRAINING.md files), so the choice is
//! stored beside the weights it was measured on. Every field is optional. It stays out of
//! `config.json`: it changes how samples are drawn, not what the networks compute, so a
//! latent's model identity does not depend on it. The ranges ([`eta_problem`],
//! [`guidance_problem`]) are the flags' too.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The file in a model folder.
pub const SAMPLER_FILE: &str = "sampler.json";

/// The sampler settings a model folder chooses; the defaults where it has no file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplerDefaults {
    /// DDIM noise scale in [0, 1]: 0 the deterministic chain, 1 the DDPM posterior's noise.
    pub eta: f64,
    /// Code guidance, a number >= 0: each step's prediction pushed this many times as far
    /// along what the sample's code changes against the prior's mean code (1: none).
    pub guidance: f64,
}

impl Default for SamplerDefaults {
    fn default() -> Self {
        Self {
            eta: 0.0,
            guidance: 1.0,
        }
    }
}

/// What is wrong with a DDIM noise scale `eta` (it must lie in [0, 1]), if anything.
pub fn eta_problem(eta: f64) -> Option<String> {
    (!(0.0..=1.0).contains(&eta)).then(|| format!("must lie in [0, 1], not {eta}"))
}

/// What is wrong with a code guidance scale (it must be a number >= 0), if anything.
pub fn guidance_problem(guidance: f64) -> Option<String> {
    (!(guidance.is_finite() && guidance >= 0.0))
        .then(|| format!("must be a number >= 0, not {guidance}"))
}

impl SamplerDefaults {
    /// Reads `dir/sampler.json`; the defaults when the folder has none.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(SAMPLER_FILE);
        let bytes = match std::fs::read(&path) {
            Ok(bytes) => bytes,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(e) => return Err(Error::import(&path, format!("cannot read it: {e}"))),
        };
        let defaults: Self = crate::strict::from_slice(&bytes).map_err(|e| {
            Error::import(
                &path,
                format!(
                    "not valid sampler settings (`eta`: a number in [0, 1], `guidance`: a number >= 0): {e}"
                ),
            )
        })?;
        for (field, problem) in [
            ("eta", eta_problem(defaults.eta)),
            ("guidance", guidance_problem(defaults.guidance)),
        ] {
            if let Some(problem) = problem {
                return Err(Error::import(&path, format!("`{field}` {problem}")));
            }
        }
        Ok(defaults)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_without_the_file_gets_the_defaults_and_a_file_is_read_strictly() {
        let dir = tempfile::tempdir().expect("dir");
        assert_eq!(
            SamplerDefaults::load(dir.path()).expect("no file"),
            SamplerDefaults::default()
        );
        let path = dir.path().join(SAMPLER_FILE);
        for (text, eta, guidance) in [
            (r#"{"eta": 1.0}"#, 1.0, 1.0),
            (r#"{"guidance": 2.5}"#, 0.0, 2.5),
        ] {
            std::fs::write(&path, text).expect("write");
            assert_eq!(
                SamplerDefaults::load(dir.path()).expect(text),
                SamplerDefaults { eta, guidance },
                "{text}"
            );
        }
        for (text, names) in [
            (r#"{"etta": 1.0}"#, "eta"),
            (r#"{"eta": 1.5}"#, "eta"),
            (r#"{"eta": "#, SAMPLER_FILE),
            (r#"{"eta": "1"}"#, "`eta`"),
            (r#"{"guidance": -1}"#, "`guidance`"),
            (r#"{"guidance": true}"#, "`guidance`"),
        ] {
            std::fs::write(&path, text).expect("write");
            let err = SamplerDefaults::load(dir.path()).expect_err(text);
            let message = err.to_string();
            assert!(
                message.contains(SAMPLER_FILE) && message.contains(names),
                "{text}: {message}"
            );
        }
    }

    #[test]
    fn the_shipped_models_choose_their_samplers() {
        let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models");
        let bench = SamplerDefaults::load(&models.join("bench")).expect("bench");
        let chair = SamplerDefaults::load(&models.join("chair")).expect("chair");
        assert_eq!(
            (bench.eta, bench.guidance),
            (1.0, 2.0),
            "measured in the bench TRAINING.md, sessions 30 and 31"
        );
        assert_eq!(
            (chair.eta, chair.guidance),
            (0.0, 1.0),
            "measured in the chair TRAINING.md, sessions 22, 28 and 31"
        );
    }
}
