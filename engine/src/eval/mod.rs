//! The edit benchmark (issue 7, DESIGN §7): a suite of edit cases on held-out shapes, run in
//! the edit path's three modes (`composite`: the exact proposal with the model's change
//! blended in around the edit; `geometry`: the proposal alone; `model`: the coupled
//! optimisation's whole-shape decode, the paper's way) and the wavelet baseline, judged on
//! geometry at the document's resolution R.
//!
//! - [`suite`]: the JSON suite format and its loader;
//! - [`baselines`]: direct wavelet-volume editing and classical geometric edits (warp / CSG);
//! - the scores: [`crate::measure::edit_quality`] (matching per operator, preservation,
//!   components and seams, symmetry, plausibility);
//! - [`report`]: the CSV and markdown tables.
//!
//! [`Evaluator::run_case`] runs one case with each requested [`Method`] and scores it; the
//! command `cns-edit eval` loads the data, loops over the cases, renders and writes the report.

pub mod baselines;
pub mod report;
pub mod suite;

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::edit::{EditEngine, ShapeState};
use crate::geometry::Volume;
use crate::measure::edit_quality::{self as quality, Matching, Preservation};
use crate::model::ShapeModel;
use crate::model::weights::{WEIGHTS_FILE, load_config};
use crate::{Error, Result};
use suite::EvalCase;

/// An editing method compared by the benchmark.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// The edit path's default: the exact proposal with the model's change composited in
    /// ([`crate::edit::composite`]).
    Composite,
    /// The coupled optimisation's whole-shape decode ([`EditEngine`]'s settings; `ours`
    /// before the composite existed).
    Model,
    /// The operator applied directly to the coarse wavelet volume ([`baselines::wavelet_edit`]).
    Wavelet,
    /// The exact geometric proposal alone ([`crate::ops::geometry::proposal`]; `warp` before).
    Geometry,
    /// The composite in Symmetric mode about x ([`EditEngine::apply_symmetric`]), on the
    /// cases marked symmetric only (its rows average those).
    Symmetric,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 5] = [
        Method::Composite,
        Method::Model,
        Method::Wavelet,
        Method::Geometry,
        Method::Symmetric,
    ];

    /// The method's name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Method::Composite => "composite",
            Method::Model => "model",
            Method::Wavelet => "wavelet",
            Method::Geometry => "geometry",
            Method::Symmetric => "symmetric",
        }
    }

    /// The method a command-line name means (the earlier names `ours` and `warp` included).
    fn from_name(name: &str) -> Option<Method> {
        match name {
            "ours" => Some(Method::Model),
            "warp" => Some(Method::Geometry),
            _ => Method::ALL.into_iter().find(|m| m.name() == name),
        }
    }

    /// Parses a comma-separated list (`composite,model,wavelet,geometry`), keeping report
    /// order and dropping repeats.
    pub fn parse_list(text: &str) -> Result<Vec<Method>> {
        let mut wanted = Vec::new();
        for part in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let Some(m) = Method::from_name(part) else {
                return Err(Error::Invalid(format!(
                    "unknown method {part:?} (expected composite, model, wavelet, geometry or symmetric)"
                )));
            };
            wanted.push(m);
        }
        if wanted.is_empty() {
            return Err(Error::Invalid("no method given".into()));
        }
        Ok(Method::ALL
            .into_iter()
            .filter(|m| wanted.contains(m))
            .collect())
    }

    /// Whether the method runs the coupled optimisation.
    fn uses_model(self) -> bool {
        matches!(self, Method::Composite | Method::Model | Method::Symmetric)
    }
}

/// Loads a model folder, optionally with the U-Net's feature block J replaced (the feature
/// layer ablation: the weights are the same, F is read at another output block).
pub fn load_model(dir: &Path, feature_block: Option<usize>, device: &Device) -> Result<ShapeModel> {
    let Some(j) = feature_block else {
        return ShapeModel::load(dir, device);
    };
    let mut config = load_config(dir)?;
    config.unet.feature_block = j;
    config
        .unet
        .validate()
        .map_err(|e| Error::Invalid(format!("--feature-block {j}: {e}")))?;
    let path = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
    let vb = VarBuilder::from_buffered_safetensors(bytes, DType::F32, device)
        .map_err(|e| Error::import(&path, format!("model weights: {e}")))?;
    ShapeModel::from_var_builder(vb, config)
        .map_err(|e| Error::import(&path, format!("model weights: {e}")))
}

/// One method's result on one case.
#[derive(Clone, Debug)]
pub struct MethodRun {
    /// The method.
    pub method: Method,
    /// The edited TSDF.
    pub volume: Volume,
    /// Matching to the request.
    pub matching: Matching,
    /// Preservation of the input outside the edited zone.
    pub preservation: Preservation,
    /// Preservation of the method's own unedited result (model: the latent's decode; wavelet:
    /// the decode of the unedited x0; composite and geometry: the input), so reconstruction
    /// error is not counted against the edit.
    pub preservation_recon: Preservation,
    /// Mirror IoU lost (cases marked symmetric only).
    pub symmetry_error: Option<f64>,
    /// Seconds of the edit itself.
    pub secs: f64,
    /// Seconds of the shape's preparation (composite and model: encoding, counted once per
    /// shape).
    pub setup_secs: f64,
    /// Optimisation steps (composite and model only).
    pub steps: Option<usize>,
    /// Components and seams.
    pub joins: quality::Joins,
    /// What the model did to the proposal (composite only).
    pub composite: Option<crate::edit::composite::CompositeReport>,
}

/// One case's results.
#[derive(Clone, Debug)]
pub struct CaseRun {
    /// Position in the suite (1-based).
    pub index: usize,
    /// A file-name-safe key (`03_delete_107eb4f1`).
    pub key: String,
    /// The case.
    pub case: EvalCase,
    /// The results, in method order.
    pub runs: Vec<MethodRun>,
}

/// The file-name key of case `index` (1-based).
pub fn case_key(index: usize, case: &EvalCase) -> String {
    let id: String = case
        .id
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .take(8)
        .collect();
    format!("{index:02}_{}_{id}", case.operator())
}

/// Settings of an [`Evaluator`].
#[derive(Clone, Debug)]
pub struct EvalSettings {
    /// Surface samples per shape of the Chamfer distances.
    pub chamfer_samples: usize,
}

impl Default for EvalSettings {
    fn default() -> Self {
        Self {
            chamfer_samples: 1000,
        }
    }
}

/// A shape prepared for every method: its encoded state (composite, model) and unedited
/// decodes at the input's resolution.
struct PreparedShape {
    state: Option<ShapeState>,
    model_recon: Option<Volume>,
    wavelet_recon: Option<Volume>,
    encode_secs: f64,
    charged: bool,
}

/// Runs cases with the methods and scores them, caching each shape's encoding.
pub struct Evaluator<'a> {
    engine: &'a EditEngine,
    methods: Vec<Method>,
    settings: EvalSettings,
    device: Device,
    shapes: HashMap<String, PreparedShape>,
}

impl<'a> Evaluator<'a> {
    /// An evaluator of `methods` with the model of `engine`, whose weights are on `device`.
    pub fn new(
        engine: &'a EditEngine,
        methods: Vec<Method>,
        settings: EvalSettings,
        device: Device,
    ) -> Self {
        Self {
            engine,
            methods,
            settings,
            device,
            shapes: HashMap::new(),
        }
    }

    /// The methods, in report order.
    pub fn methods(&self) -> &[Method] {
        &self.methods
    }

    fn prepare(
        &mut self,
        id: &str,
        input: &Volume,
        on_step: &mut dyn FnMut(&str, usize, usize) -> Result<()>,
    ) -> Result<&mut PreparedShape> {
        if !self.shapes.contains_key(id) {
            let start = Instant::now();
            let state = if self.methods.iter().any(|m| m.uses_model()) {
                Some(
                    self.engine
                        .from_volume(input, &mut |done, total| on_step("encode", done, total))?,
                )
            } else {
                None
            };
            let encode_secs = start.elapsed().as_secs_f64();
            let model_recon = state.as_ref().map(|s| s.model_volume.resampled(input.n));
            let wavelet_recon = if self.methods.contains(&Method::Wavelet) {
                let model = self.engine.model();
                let at_model = input.resampled(self.engine.resolution());
                let recon = model.decode(&model.coarse_of(&at_model, &self.device)?)?;
                Some(recon.resampled(input.n))
            } else {
                None
            };
            self.shapes.insert(
                id.to_owned(),
                PreparedShape {
                    state,
                    model_recon,
                    wavelet_recon,
                    encode_secs,
                    charged: false,
                },
            );
        }
        self.shapes
            .get_mut(id)
            .ok_or_else(|| Error::Invalid(format!("shape {id} was not prepared")))
    }

    /// Runs case `index` (1-based) on `input`, the exact TSDF of its shape at the document's
    /// resolution R (the model sees it resampled to its own). `on_step(stage, done, total)` sees the encoding's model calls and the
    /// optimisation's steps; an error from it stops the case.
    pub fn run_case(
        &mut self,
        index: usize,
        case: &EvalCase,
        input: &Volume,
        on_step: &mut dyn FnMut(&str, usize, usize) -> Result<()>,
    ) -> Result<CaseRun> {
        let engine = self.engine;
        engine.validate(&case.operations)?;
        let truncation = engine.model().config.representation.truncation;
        let samples = self.settings.chamfer_samples;
        let methods = self.methods.clone();
        let device = self.device.clone();
        let prepared = self.prepare(&case.id, input, on_step)?;
        let setup_secs = if prepared.charged {
            0.0
        } else {
            prepared.charged = true;
            prepared.encode_secs
        };
        // One optimisation serves both model methods: the composite is the engine's result,
        // the model's whole-shape decode its `model_volume`.
        let mut model_edit = None;
        if methods.iter().any(|m| m.uses_model()) {
            let state = prepared.state.as_ref().ok_or_else(|| {
                Error::Invalid("the shape was not encoded for the model methods".into())
            })?;
            let start = Instant::now();
            let (edited, outcome) = engine.apply_detailed(
                state,
                &case.operations,
                case.protect.as_ref(),
                &mut |p| on_step("edit", p.step, p.max_steps),
            )?;
            model_edit = Some((edited, outcome, start.elapsed().as_secs_f64()));
        }
        let mut symmetric_edit = None;
        if methods.contains(&Method::Symmetric) && case.symmetric {
            let state = prepared.state.as_ref().ok_or_else(|| {
                Error::Invalid("the shape was not encoded for the model methods".into())
            })?;
            let start = Instant::now();
            let (edited, outcome) = engine.apply_symmetric(
                state,
                &case.operations,
                case.protect.as_ref(),
                Some(crate::ops::symmetry::MirrorAxis::X),
                &mut |p| on_step("symmetric edit", p.step, p.max_steps),
            )?;
            symmetric_edit = Some((edited, outcome, start.elapsed().as_secs_f64()));
        }
        // The proposal is the geometry method's result and defines the zone every method is
        // measured in: made once per case.
        let proposal_start = Instant::now();
        let proposal = crate::ops::geometry::proposal(input, &case.operations, truncation)?;
        let proposal_secs = proposal_start.elapsed().as_secs_f64();
        let seam_band = engine.config().composite.seam_band;
        let zone = quality::CaseZone::new(input, &proposal, &case.operations, seam_band);
        let mut runs = Vec::with_capacity(methods.len());
        for method in methods {
            if method == Method::Symmetric && !case.symmetric {
                continue;
            }
            let start = Instant::now();
            let mut report = None;
            let (volume, recon, steps, secs): (Volume, &Volume, Option<usize>, Option<f64>) =
                match (method, &model_edit) {
                    (Method::Composite, Some((edited, outcome, secs))) => {
                        report = Some(outcome.composite);
                        (
                            Volume::clone(&edited.volume),
                            input,
                            Some(outcome.steps),
                            Some(*secs),
                        )
                    }
                    (Method::Model, Some((edited, outcome, secs))) => {
                        let recon = prepared.model_recon.as_ref().ok_or_else(|| {
                            Error::Invalid("the shape was not encoded for model".into())
                        })?;
                        (
                            edited.model_volume.resampled(input.n),
                            recon,
                            Some(outcome.steps),
                            Some(*secs),
                        )
                    }
                    (Method::Symmetric, _) => {
                        let (edited, outcome, secs) = symmetric_edit.as_ref().ok_or_else(|| {
                            Error::Invalid("the symmetric edit did not run".into())
                        })?;
                        report = Some(outcome.composite);
                        (
                            Volume::clone(&edited.volume),
                            input,
                            Some(outcome.steps),
                            Some(*secs),
                        )
                    }
                    (Method::Composite | Method::Model, None) => {
                        return Err(Error::Invalid("the model edit did not run".into()));
                    }
                    (Method::Wavelet, _) => {
                        let recon = prepared.wavelet_recon.as_ref().ok_or_else(|| {
                            Error::Invalid("the shape was not prepared for wavelet".into())
                        })?;
                        let at_model = input.resampled(engine.resolution());
                        let volume = baselines::wavelet_edit(
                            engine.model(),
                            &at_model,
                            &case.operations,
                            &device,
                        )?;
                        (volume.resampled(input.n), recon, None, None)
                    }
                    (Method::Geometry, _) => (proposal.clone(), input, None, Some(proposal_secs)),
                };
            let secs = secs.unwrap_or_else(|| start.elapsed().as_secs_f64());
            let ops = &case.operations;
            runs.push(MethodRun {
                method,
                matching: quality::matching(input, &volume, ops),
                preservation: quality::preservation(input, &volume, ops, truncation, samples),
                preservation_recon: quality::preservation(recon, &volume, ops, truncation, samples),
                symmetry_error: case
                    .symmetric
                    .then(|| quality::symmetry_error(input, &volume)),
                secs,
                setup_secs: if method.uses_model() { setup_secs } else { 0.0 },
                steps,
                joins: quality::joins(&zone, &volume),
                composite: report,
                volume,
            });
        }
        tracing::info!(case = index, name = %case.name, "case evaluated");
        Ok(CaseRun {
            index,
            key: case_key(index, case),
            case: case.clone(),
            runs,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn method_lists_parse_in_report_order() {
        assert_eq!(
            Method::parse_list("warp, ours,warp").expect("parses"),
            vec![Method::Model, Method::Geometry]
        );
        assert_eq!(
            Method::parse_list("geometry,composite").expect("parses"),
            vec![Method::Composite, Method::Geometry]
        );
        let err = Method::parse_list("ours,magic").expect_err("unknown");
        assert!(err.to_string().contains("magic"));
        assert!(Method::parse_list(" , ").is_err());
    }
}
