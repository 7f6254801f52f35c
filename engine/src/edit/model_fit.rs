//! How well the model knows a shape, measured when the shape is loaded: its reconstruction
//! IoU (the latent's decode against the shape itself, at the model's resolution), how far its
//! code lies from the code prior, its denoising error (the diffusion loss of the shape
//! under the encoder's own code, before refinement fits the code to it: the likelihood proxy
//! of a diffusion model) and that error over how much shape the volume holds (its relative
//! error). A model trained on benches pushes a torus toward a bench; the
//! editor says so instead of editing silently.
//!
//! Measured on the shipped bench model (session 10): refinement and the inversion at t = 200
//! reconstruct almost anything (a torus at IoU 0.99, an airplane at 0.97), so the IoU only
//! catches what the model cannot even reproduce. Session 15: over the 134 validation benches
//! the denoising error has median 0.106 and limit 0.219, and the code's pull (the gradient of
//! that error with respect to the encoder's code, in the prior's units: one backward at load)
//! median 0.0012 and limit 0.0040; a torus (denoising error 0.251), an airplane (pull 0.0045)
//! and a gear (0.237, pull 0.0050) fall outside. The pull replaced the distance of a code the
//! z refinement had moved for ten steps, which told the airplane apart by 4.5% where the pull
//! does by 13% (`examples/fit_sweep.rs`, docs/EVAL.md), and let the refinement go (1.2 s of
//! the load).
//!
//! Session 19: a v-prediction model denoises small, smooth shapes as easily as its median
//! bench (the session-18 candidate, fine-tune step 3647: the airplane's denoising error 0.122
//! against the validation median 0.116, its pull 0.58 of the limit), so neither measure calls
//! it unfamiliar. The denoising error over what the shape holds (its
//! [`ModelFit::relative_error`]: the error over the coarse volume's distance from an empty
//! one, the same load's numbers, no model call) does: with the shipped v-model (step 5305) the
//! airplane's is 0.262 against the limit 0.184 (median 0.129), while the torus and the gear
//! are caught by the error itself (`examples/familiarity_sweep.rs` compares the candidates: per
//! timestep, with the prior's mean code, a DDIM round trip, the worst cells). The same holds
//! for the eps-model (torus and gear by the error, the airplane by the relative error, 0.260
//! against 0.183), so the pull caught nothing the two others miss on either model and only
//! added validation shapes called unfamiliar (11 of 134 with it on the eps-model, 9 without;
//! 9 and 8 on the v-model): it is gone, and with it the load's backward pass. The encoder's
//! own code distance is reported, and judged only for a model whose limits have no denoising
//! error: it catches only what the denoising error catches.
//!
//! The limits are not guessed: `cns-edit fit-limits` loads every validation shape (never
//! trained on) through the editor's own load path and writes [`FitLimits`] into the model
//! folder ([`LIMITS_FILE`]) from the spread it measured. A shape is unfamiliar when its IoU is
//! below what all but [`TAIL`] of the validation shapes reach, or its denoising error or its
//! relative error is above all but that share of theirs.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::ShapeState;
use crate::geometry::atomic::write_atomic;
use crate::measure;
use crate::model::prior::LatentPrior;
use crate::{Error, Result};

/// File name of the limits inside a model folder.
pub const LIMITS_FILE: &str = "fit_limits.json";

/// The timesteps of the denoising error (one noised copy each, one batched U-Net call).
pub const FIT_TIMESTEPS: [usize; 6] = [25, 75, 150, 250, 400, 600];

/// The seed of the denoising error's noise (fixed: the same shape always measures the same).
pub const FIT_SEED: u64 = 7;

/// The share of validation shapes each limit lets fall outside (so at most three times this
/// share of shapes like the training data is called unfamiliar; `fit-limits` prints how many
/// of the validation shapes are).
pub const TAIL: f64 = 0.025;

/// How well the model knows one shape.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelFit {
    /// Occupancy IoU of the latent's decode against the shape, at the model's resolution.
    pub recon_iou: f64,
    /// The code's distance under the prior ([`LatentPrior::code_distance`]), when the model
    /// has a prior.
    pub code_distance: Option<f64>,
    /// The denoising error at load ([`ShapeState::denoising_error`]).
    #[serde(default)]
    pub denoising_error: Option<f64>,
    /// The denoising error over the shape's energy ([`ShapeState::shape_energy`]): a ratio
    /// (error in noise units over energy in the coarse volume's), how much the model fails to
    /// explain for how much shape there is. A small, smooth shape has a small error whatever
    /// the model knows (an airplane's thin wing on a bar denoises as
    /// easily as a median bench for the v-prediction model); over its energy it does not.
    #[serde(default)]
    pub relative_error: Option<f64>,
}

impl ModelFit {
    /// Measures `state` (just loaded: its decode `model_volume` against its `volume`).
    pub fn of(state: &ShapeState, prior: Option<&LatentPrior>) -> ModelFit {
        let model = &state.model_volume;
        let shape = state.volume.resampled(model.n);
        ModelFit {
            recon_iou: measure::iou(&shape, model),
            code_distance: prior.and_then(|p| p.code_distance(&state.latent.z)),
            denoising_error: state.denoising_error,
            relative_error: relative_error(state.denoising_error, state.shape_energy),
        }
    }
}

/// `error / energy` when both are measured and the ratio is finite (an empty volume has no
/// energy: nothing to judge).
fn relative_error(error: Option<f64>, energy: Option<f64>) -> Option<f64> {
    error
        .zip(energy)
        .filter(|&(_, energy)| energy > 0.0)
        .map(|(error, energy)| error / energy)
        .filter(|r| r.is_finite())
}

/// The limits of the shapes a model knows, measured on its validation split.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitLimits {
    /// Shapes reconstructed worse than this are unfamiliar.
    pub min_recon_iou: f64,
    /// Codes further out than this are unfamiliar (none without a prior).
    pub max_code_distance: Option<f64>,
    /// How many validation shapes the limits were measured on.
    pub shapes: usize,
    /// The validation shapes' median IoU and code distance, for the explanation.
    pub median_recon_iou: f64,
    /// See [`Self::median_recon_iou`].
    pub median_code_distance: Option<f64>,
    /// Shapes with a larger denoising error are unfamiliar (none when not measured).
    #[serde(default)]
    pub max_denoising_error: Option<f64>,
    /// See [`Self::median_recon_iou`].
    #[serde(default)]
    pub median_denoising_error: Option<f64>,
    /// Shapes whose denoising error is a larger share of their energy than this are
    /// unfamiliar (none when not measured).
    #[serde(default)]
    pub max_relative_error: Option<f64>,
    /// See [`Self::median_recon_iou`].
    #[serde(default)]
    pub median_relative_error: Option<f64>,
}

impl FitLimits {
    /// The limits of `fits` (the validation split's): the [`TAIL`] quantile of the IoUs from
    /// below, and of the denoising and relative errors from above where every shape has them;
    /// the code distances' from above only where the denoising error is not measured. (A
    /// limit a file holds is judged: [`Self::judge`] does not repeat that rule.)
    pub fn from_fits(fits: &[ModelFit]) -> Result<FitLimits> {
        if fits.is_empty() {
            return Err(Error::Invalid("fit limits need at least one shape".into()));
        }
        let ious: Vec<f64> = fits.iter().map(|f| f.recon_iou).collect();
        let distances: Vec<f64> = fits.iter().filter_map(|f| f.code_distance).collect();
        let with_distances = distances.len() == fits.len();
        let errors: Vec<f64> = fits.iter().filter_map(|f| f.denoising_error).collect();
        let with_errors = errors.len() == fits.len();
        let relative: Vec<f64> = fits.iter().filter_map(|f| f.relative_error).collect();
        let with_relative = relative.len() == fits.len();
        Ok(FitLimits {
            min_recon_iou: quantile(&ious, TAIL),
            // The denoising error replaces the code's distance where both are measured: the
            // distance only catches what the error catches, and as one more measure it would
            // call more shapes like the training data unfamiliar.
            max_code_distance: (with_distances && !with_errors)
                .then(|| quantile(&distances, 1.0 - TAIL)),
            shapes: fits.len(),
            median_recon_iou: quantile(&ious, 0.5),
            median_code_distance: with_distances.then(|| quantile(&distances, 0.5)),
            max_denoising_error: with_errors.then(|| quantile(&errors, 1.0 - TAIL)),
            median_denoising_error: with_errors.then(|| quantile(&errors, 0.5)),
            max_relative_error: with_relative.then(|| quantile(&relative, 1.0 - TAIL)),
            median_relative_error: with_relative.then(|| quantile(&relative, 0.5)),
        })
    }

    /// Why `fit` lies outside the limits, or `None` when it is within them.
    pub fn judge(&self, fit: &ModelFit) -> Option<String> {
        const PERCENT: f64 = 100.0 * (1.0 - TAIL);
        let mut why = Vec::new();
        if fit.recon_iou < self.min_recon_iou {
            why.push(format!(
                "it reconstructs it with IoU {:.2}, below the {:.2} that {:.1}% of its \
                 validation shapes reach (median {:.2})",
                fit.recon_iou, self.min_recon_iou, PERCENT, self.median_recon_iou
            ));
        }
        if let (Some(d), Some(max)) = (fit.code_distance, self.max_code_distance)
            && d > max
        {
            why.push(format!(
                "its code lies {d:.2} from the codes it knows, beyond the {max:.2} of {:.1}% \
                 of its validation shapes (median {:.2})",
                PERCENT,
                self.median_code_distance.unwrap_or(f64::NAN)
            ));
        }
        if let (Some(e), Some(max)) = (fit.denoising_error, self.max_denoising_error)
            && e > max
        {
            why.push(format!(
                "it explains the shape with denoising error {e:.3}, above the {max:.3} of {:.1}% \
                 of its validation shapes (median {:.3})",
                PERCENT,
                self.median_denoising_error.unwrap_or(f64::NAN)
            ));
        }
        if let (Some(r), Some(max)) = (fit.relative_error, self.max_relative_error)
            && r > max
        {
            why.push(format!(
                "its denoising error is {r:.3} of what the shape holds (its distance from an \
                 empty volume), above the {max:.3} of {:.1}% of its validation shapes (median \
                 {:.3})",
                PERCENT,
                self.median_relative_error.unwrap_or(f64::NAN)
            ));
        }
        (!why.is_empty()).then(|| why.join("; "))
    }

    /// Reads `dir/fit_limits.json`; `Ok(None)` when the model has none.
    pub fn load(dir: &Path) -> Result<Option<FitLimits>> {
        let path = dir.join(LIMITS_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(Error::import(&path, format!("cannot read it: {e}"))),
        };
        let limits: FitLimits = serde_json::from_str(&text)
            .map_err(|e| Error::import(&path, format!("not valid fit limits: {e}")))?;
        let finite = limits.min_recon_iou.is_finite()
            && limits.max_code_distance.is_none_or(f64::is_finite)
            && limits.max_denoising_error.is_none_or(f64::is_finite)
            && limits.max_relative_error.is_none_or(f64::is_finite);
        if !finite || !(0.0..=1.0).contains(&limits.min_recon_iou) {
            return Err(Error::import(
                &path,
                format!(
                    "min_recon_iou must lie in [0, 1] and the other limits be finite (got {}, {:?}, {:?}, {:?})",
                    limits.min_recon_iou,
                    limits.max_code_distance,
                    limits.max_denoising_error,
                    limits.max_relative_error
                ),
            ));
        }
        Ok(Some(limits))
    }

    /// Writes `dir/fit_limits.json` atomically (replacing one there only with `overwrite`).
    pub fn save(&self, dir: &Path, overwrite: bool) -> Result<()> {
        let json = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Invalid(format!("fit limits: {e}")))?;
        write_atomic(&dir.join(LIMITS_FILE), overwrite, |w| {
            w.write_all(json.as_bytes())?;
            w.write_all(b"\n")
        })
    }
}

/// The `q` quantile of `values` (nearest rank on the sorted values).
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = (q * (v.len() - 1) as f64).round() as usize;
    v[rank.min(v.len() - 1)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit(recon_iou: f64, code_distance: f64) -> ModelFit {
        ModelFit {
            recon_iou,
            code_distance: Some(code_distance),
            denoising_error: None,
            relative_error: None,
        }
    }

    #[test]
    fn limits_come_from_the_tails_and_judge_both_measures() {
        // 41 shapes: IoU 0.60 ..= 1.00 in steps of 0.01, distances 1.0 ..= 3.0 (no denoising
        // error: a model without the diffusion measures, judged by its code's distance).
        let fits: Vec<ModelFit> = (0..=40)
            .map(|i| fit(0.6 + 0.01 * i as f64, 1.0 + 0.05 * i as f64))
            .collect();
        let limits = FitLimits::from_fits(&fits).unwrap();
        assert!((limits.min_recon_iou - 0.61).abs() < 1e-9, "{limits:?}");
        assert!((limits.max_code_distance.unwrap() - 2.95).abs() < 1e-9);
        assert!((limits.median_recon_iou - 0.8).abs() < 1e-9);
        assert_eq!(limits.max_denoising_error, None);
        assert_eq!(limits.judge(&fit(0.8, 2.0)), None);
        let low = limits.judge(&fit(0.4, 2.0)).expect("IoU below the limit");
        assert!(low.contains("IoU 0.40") && !low.contains("code"), "{low}");
        let far = limits.judge(&fit(0.9, 5.0)).expect("code beyond the limit");
        assert!(far.contains("5.00") && !far.contains("IoU"), "{far}");
        assert!(limits.judge(&fit(0.4, 5.0)).unwrap().contains("; "));
        // Where the denoising error is measured it is judged, and the code's distance is not.
        let with_error: Vec<ModelFit> = fits
            .iter()
            .enumerate()
            .map(|(i, f)| ModelFit {
                denoising_error: Some(0.1 * (1.0 + 0.05 * i as f64)),
                ..*f
            })
            .collect();
        let error_limits = FitLimits::from_fits(&with_error).unwrap();
        assert_eq!(error_limits.max_code_distance, None);
        assert!((error_limits.max_denoising_error.unwrap() - 0.295).abs() < 1e-9);
        assert!(error_limits.median_code_distance.is_some());
        let noisy = ModelFit {
            denoising_error: Some(0.5),
            ..fit(0.9, 2.0)
        };
        let why = error_limits
            .judge(&noisy)
            .expect("denoising error above the limit");
        assert!(
            why.contains("denoising error 0.500") && !why.contains("IoU"),
            "{why}"
        );
        let far_but_explained = ModelFit {
            denoising_error: Some(0.1),
            ..fit(0.9, 50.0)
        };
        assert_eq!(error_limits.judge(&far_but_explained), None);
        // Without a prior or the diffusion measures only the IoU is judged.
        let no_prior = FitLimits::from_fits(&[ModelFit {
            recon_iou: 0.9,
            code_distance: None,
            denoising_error: None,
            relative_error: None,
        }])
        .unwrap();
        assert_eq!(no_prior.max_code_distance, None);
        assert_eq!(no_prior.judge(&fit(0.95, 100.0)), None);
        assert_eq!(no_prior.max_denoising_error, None);
        assert_eq!(no_prior.max_relative_error, None);
        assert!(FitLimits::from_fits(&[]).is_err());
        // Limits written when the code's pull was judged (sessions 15-18) still load, without it.
        let mut old = serde_json::to_value(&error_limits).unwrap();
        let map = old.as_object_mut().unwrap();
        map.insert("max_code_gradient".into(), serde_json::json!(0.004));
        map.insert("median_code_gradient".into(), serde_json::json!(0.001));
        let old: FitLimits = serde_json::from_value(old).unwrap();
        assert_eq!(old, error_limits);
    }

    #[test]
    fn the_relative_error_is_judged_where_measured() {
        // 41 shapes: relative error 0.10 ..= 0.30 in steps of 0.005.
        let fits: Vec<ModelFit> = (0..=40)
            .map(|i| ModelFit {
                relative_error: Some(0.1 + 0.005 * i as f64),
                ..fit(0.9, 1.0)
            })
            .collect();
        let limits = FitLimits::from_fits(&fits).unwrap();
        assert!((limits.max_relative_error.unwrap() - 0.295).abs() < 1e-9);
        assert!((limits.median_relative_error.unwrap() - 0.2).abs() < 1e-9);
        // A shape of small error but smaller energy: called unfamiliar by this measure alone.
        let thin = ModelFit {
            relative_error: Some(0.6),
            ..fit(0.97, 1.0)
        };
        let why = limits.judge(&thin).expect("relative error above the limit");
        assert!(
            why.contains("0.600 of what the shape holds") && !why.contains("IoU"),
            "{why}"
        );
        assert_eq!(
            limits.judge(&ModelFit {
                relative_error: Some(0.2),
                ..thin
            }),
            None
        );
        // A limit file without the measure judges without it.
        let mut old = serde_json::to_value(&limits).unwrap();
        let map = old.as_object_mut().unwrap();
        map.remove("max_relative_error");
        map.remove("median_relative_error");
        let old: FitLimits = serde_json::from_value(old).unwrap();
        assert_eq!(old.judge(&thin), None);
        // Beside the denoising error (the shipped models' limits): a shape whose error is
        // within its limit is still called unfamiliar by its relative error alone.
        let both: Vec<ModelFit> = fits
            .iter()
            .map(|f| ModelFit {
                denoising_error: Some(0.1),
                ..*f
            })
            .collect();
        let both_limits = FitLimits::from_fits(&both).unwrap();
        assert!(both_limits.max_denoising_error.is_some());
        assert_eq!(both_limits.max_code_distance, None);
        let simple = ModelFit {
            denoising_error: Some(0.05),
            relative_error: Some(0.6),
            ..fit(0.97, 1.0)
        };
        let why = both_limits.judge(&simple).expect("relative error above");
        assert!(
            why.contains("of what the shape holds") && !why.contains("explains the shape"),
            "{why}"
        );
        // The ratio: nothing for an empty volume or an error that is not a number.
        assert_eq!(relative_error(Some(0.2), Some(0.5)), Some(0.4));
        assert_eq!(relative_error(Some(0.2), Some(0.0)), None);
        assert_eq!(relative_error(Some(f64::NAN), Some(1.0)), None);
        assert_eq!(relative_error(None, Some(1.0)), None);
        // One shape without it (e.g. a restored session's): no limit is set.
        let mut partial = fits.clone();
        partial[0].relative_error = None;
        assert_eq!(
            FitLimits::from_fits(&partial).unwrap().max_relative_error,
            None
        );
    }

    #[test]
    fn limits_round_trip_and_bad_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(FitLimits::load(dir.path()).unwrap(), None);
        let limits = FitLimits::from_fits(&[fit(0.7, 1.0), fit(0.9, 2.0)]).unwrap();
        limits.save(dir.path(), false).unwrap();
        assert_eq!(FitLimits::load(dir.path()).unwrap(), Some(limits.clone()));
        assert!(
            limits.save(dir.path(), false).is_err(),
            "no silent overwrite"
        );
        limits.save(dir.path(), true).unwrap();
        std::fs::write(dir.path().join(LIMITS_FILE), "{\"min_recon_iou\": 3}").unwrap();
        let err = FitLimits::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains(LIMITS_FILE), "{err}");
        let bad = serde_json::to_string(&FitLimits {
            min_recon_iou: 1.5,
            ..limits
        })
        .unwrap();
        std::fs::write(dir.path().join(LIMITS_FILE), bad).unwrap();
        let err = FitLimits::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("min_recon_iou"), "{err}");
    }
}
