//! Edits that keep the user's shape: the exact geometric proposal, with the model's change
//! blended in only around the edit.
//!
//! The document holds the input's exact TSDF at a display/export resolution R (default
//! [`DEFAULT_RESOLUTION`]). An edit is
//!
//! - the **proposal** `P`: the operations applied to the exact TSDF geometrically
//!   ([`crate::ops::geometry::proposal`]): what a classical 3D tool would do;
//! - the **model's edit**: the coupled optimisation, decoded at the model's resolution
//!   (`M_after`), beside the decode of the latent before the edit (`M_before`);
//! - the **composite**: inside a zone around the edit (the cells the proposal changes and the
//!   edited zone of [`EditZone`], dilated by a seam band over which a weight `w` falls
//!   smoothly from 1 to 0), the model's change is added:
//!   - [`CompositeForm::Residual`] (default): `P + w (M_after - op(M_before))`, where
//!     `op(M_before)` is the same proposal applied to the model's own reconstruction, so the
//!     model's reconstruction error cancels and only what the model *changes* is kept;
//!   - [`CompositeForm::Replace`]: `P + w (M_after - P)`, the zone replaced by the model's
//!     output (the alternative the issue asked to measure against).
//!
//! The change is capped at [`CompositeSettings::max_change_cells`] cells of the document's
//! grid (a trust region: measured on the eval suite, the uncapped change undid much of what
//! the user asked, e.g. copy IoU 0.62 against the proposal's 0.92), and the model's
//! optimisation is held to [`CompositeSettings::max_model_steps`]. Outside the zone (`w = 0`)
//! the result is the input's TSDF, bit for bit. The model's share `s` scales `w`; it is
//! lowered (1, 1/2, 1/4, then 0: the proposal alone) until the composite has no more
//! 6-connected solid components than the proposal, keeps an occupancy IoU of at least
//! [`CompositeSettings::min_zone_iou`] with the proposal over the zone, and, for a drag,
//! keeps a solid cell centre within one cell of the target (as the proposal does): the model
//! can never tear the shape or undo the user's move.
//!
//! [`CompositeMode`] picks the result: the composite, the proposal alone (`geometry`), or the
//! model's whole-shape decode (`model`, the paper's way, resampled to R).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::geometry::Volume;
use crate::geometry::components::count_components;
use crate::geometry::edt::squared_distance_to;
use crate::ops::Operation;
use crate::ops::geometry::{EditZone, proposal};
use crate::ops::warp::falloff;
use crate::{Error, Result};

/// The document's default TSDF resolution.
pub const DEFAULT_RESOLUTION: usize = 128;

/// The resolutions a document may use.
pub const RESOLUTION_RANGE: std::ops::RangeInclusive<usize> = 64..=256;

/// Checks a document resolution (`field` names the option or setting in the message).
pub fn check_resolution(n: usize, field: &str) -> Result<()> {
    if RESOLUTION_RANGE.contains(&n) {
        Ok(())
    } else {
        Err(Error::Invalid(format!(
            "{field}: resolution {n} is outside {}-{}",
            RESOLUTION_RANGE.start(),
            RESOLUTION_RANGE.end()
        )))
    }
}

/// What an edit's result is made of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CompositeMode {
    /// The proposal with the model's change blended in around the edit (the default).
    #[default]
    Composite,
    /// The exact geometric proposal alone (no model).
    Geometry,
    /// The model's whole-shape decode (the paper's way).
    Model,
}

impl CompositeMode {
    /// Every mode, in the order the UI lists them.
    pub const ALL: [CompositeMode; 3] = [Self::Composite, Self::Geometry, Self::Model];

    /// The mode's name as the CLI and the settings write it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Composite => "composite",
            Self::Geometry => "geometry",
            Self::Model => "model",
        }
    }

    /// The mode named `name`.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "unknown edit mode {name:?} (expected composite, geometry or model)"
                ))
            })
    }
}

/// How the model's output enters the zone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CompositeForm {
    /// `P + w (M_after - op(M_before))`: the model's change only.
    #[default]
    Residual,
    /// `P + w (M_after - P)`: the model's output replaces the zone.
    Replace,
}

/// Settings of the composite.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompositeSettings {
    /// The result's make-up.
    pub mode: CompositeMode,
    /// How the model's output enters the zone.
    pub form: CompositeForm,
    /// Width (world units) of the seam band over which the model's weight falls to 0.
    pub seam_band: f32,
    /// The most the model may move the proposal's TSDF, in cells of the document's grid
    /// (a trust region: the model refines the edit, it does not redo it); infinite: no cap.
    #[serde(default = "default_max_change")]
    pub max_change_cells: f32,
    /// The model's optimisation steps at most when its change is composited (the proposal
    /// already does what was asked; the stop rules usually end earlier).
    #[serde(default = "default_max_model_steps")]
    pub max_model_steps: usize,
    /// The least occupancy IoU the result must keep with the proposal over the zone (the
    /// model may refine what the user asked for, not undo it: 0.9 is "within 10%").
    #[serde(default = "default_min_zone_iou")]
    pub min_zone_iou: f32,
}

fn default_min_zone_iou() -> f32 {
    0.9
}

fn default_max_change() -> f32 {
    1.0
}

/// 30: on the eval suite (48 cases, the shipped bench model, session 18) budgets of 30, 60
/// and 150 steps gave the same composite on every case (the same model share, every metric
/// equal to four digits): the stop rules end 37 of the 48 cases by then, and the 11 that ran
/// past 30 (5 drags at the budget among them) had their model change refused at every
/// budget. Above 30 the steps cost time only (docs/EVAL.md, "Spending the faster step").
fn default_max_model_steps() -> usize {
    30
}

impl Default for CompositeSettings {
    fn default() -> Self {
        Self {
            mode: CompositeMode::Composite,
            form: CompositeForm::Residual,
            // Two cells of the model's 64^3 grid.
            seam_band: 0.0625,
            max_change_cells: default_max_change(),
            max_model_steps: default_max_model_steps(),
            min_zone_iou: default_min_zone_iou(),
        }
    }
}

/// What the model did to an edit's proposal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompositeReport {
    /// The mode the result was made in.
    pub mode: CompositeMode,
    /// The model's share that passed the checks (1: all of it; 0: the proposal alone).
    pub model_share: f32,
    /// Solid components of the input.
    pub input_components: usize,
    /// Solid components of the proposal.
    pub proposal_components: usize,
    /// Solid components of the result.
    pub components: usize,
    /// Cells whose occupancy differs between the result and the proposal.
    pub flipped_cells: usize,
    /// Mean |result - proposal| over the zone (`w > 0`), world units.
    pub mean_change: f32,
    /// Cells with `w > 0` (the whole grid in `model` mode, none in `geometry` mode).
    pub zone_cells: usize,
}

/// A composited edit and what the model did to it.
#[derive(Clone, Debug)]
pub struct Composited {
    /// The result at the input's resolution.
    pub volume: Volume,
    /// The model's part in it.
    pub report: CompositeReport,
}

/// The per-cell weight of the model's change at the resolution of `input`: 1 on the cells
/// the proposal changes and in the edited zone, falling to 0 over `seam_band`.
pub fn zone_weight(
    input: &Volume,
    proposal: &Volume,
    ops: &[Operation],
    seam_band: f32,
) -> Vec<f32> {
    let n = input.n;
    let zone = EditZone::new(ops);
    let mut mask = vec![false; input.data.len()];
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let idx = input.index(i, j, k);
                mask[idx] = input.data[idx] != proposal.data[idx]
                    || zone.contains(input.cell_center(i, j, k));
            }
        }
    }
    let band_cells = seam_band / input.voxel_size();
    squared_distance_to(&mask, [n; 3], true)
        .into_iter()
        .map(|d2| {
            if d2 == 0.0 {
                1.0
            } else if band_cells <= 0.0 {
                0.0
            } else {
                falloff(d2.sqrt(), band_cells)
            }
        })
        .collect()
}

/// Distance from `p` to the nearest centre of a solid cell (`value < 0`) of `volume` within
/// `reach` cells of it (`f32::INFINITY` when there is none that close).
fn nearest_solid(volume: &Volume, p: Vec3, reach: i32) -> f32 {
    let n = volume.n as i32;
    let g = volume.grid_from_world(p).round().as_ivec3();
    let mut best = f32::INFINITY;
    for di in -reach..=reach {
        for dj in -reach..=reach {
            for dk in -reach..=reach {
                let c = g + glam::IVec3::new(di, dj, dk);
                if c.min_element() < 0 || c.max_element() >= n {
                    continue;
                }
                let (i, j, k) = (c.x as usize, c.y as usize, c.z as usize);
                if volume.get(i, j, k) < 0.0 {
                    best = best.min(volume.cell_center(i, j, k).distance(p));
                }
            }
        }
    }
    best
}

/// True when `result` reaches every drag's target: a solid cell centre within one cell of
/// it, or no farther than the proposal's nearest (when the proposal does not reach it).
fn drags_held(result: &Volume, proposal: &Volume, ops: &[Operation]) -> bool {
    let h = result.voxel_size();
    ops.iter().all(|op| match op {
        Operation::Drag { target, .. } => {
            let wanted = nearest_solid(proposal, *target, 3).max(h);
            nearest_solid(result, *target, 3) <= wanted
        }
        _ => true,
    })
}

/// One edit's composite, set up once (zone weights, the operator on the model's
/// reconstruction) and then applied to the model's output: each preview's and the final one.
pub struct Compositor<'a> {
    input: &'a Volume,
    proposal: &'a Volume,
    ops: &'a [Operation],
    truncation: f32,
    settings: CompositeSettings,
    weight: Vec<f32>,
    zone_cells: usize,
    operated_before: Option<Volume>,
    input_components: usize,
    proposal_components: usize,
}

impl<'a> Compositor<'a> {
    /// The composite of an edit of `input` whose exact proposal is `proposal` (both at the
    /// document's resolution), against the model's reconstruction `model_before`.
    pub fn new(
        input: &'a Volume,
        proposal_volume: &'a Volume,
        model_before: &Volume,
        ops: &'a [Operation],
        truncation: f32,
        settings: CompositeSettings,
    ) -> Result<Self> {
        if proposal_volume.n != input.n {
            return Err(Error::Invalid(format!(
                "composite: the proposal is {}^3, the input {}^3",
                proposal_volume.n, input.n
            )));
        }
        let composite = settings.mode == CompositeMode::Composite;
        let weight = if composite {
            zone_weight(input, proposal_volume, ops, settings.seam_band)
        } else {
            Vec::new()
        };
        let operated_before = match (composite, settings.form) {
            (true, CompositeForm::Residual) => Some(proposal(model_before, ops, truncation)?),
            _ => None,
        };
        Ok(Self {
            input,
            proposal: proposal_volume,
            ops,
            truncation,
            settings,
            zone_cells: weight.iter().filter(|&&v| v > 0.0).count(),
            weight,
            operated_before,
            input_components: count_components(input, 0.0),
            proposal_components: count_components(proposal_volume, 0.0),
        })
    }

    /// The model's change at each zone cell (0 elsewhere).
    fn change(&self, model_after: &Volume) -> Vec<f32> {
        let n = self.input.n;
        let mut change = vec![0.0f32; self.input.data.len()];
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let idx = self.input.index(i, j, k);
                    if self.weight[idx] == 0.0 {
                        continue;
                    }
                    let p: Vec3 = self.input.cell_center(i, j, k);
                    let after = model_after.sample(p);
                    change[idx] = match &self.operated_before {
                        Some(before) => after - before.sample(p),
                        None => after - self.proposal.data[idx],
                    };
                }
            }
        }
        change
    }

    /// The composite at model share `share`, and its mean change over the zone.
    fn build(&self, change: &[f32], share: f32) -> (Volume, f32) {
        let mut out = self.input.clone();
        let mut total = 0.0f64;
        let cap = self.settings.max_change_cells.max(0.0) * self.input.voxel_size();
        for (idx, &w) in self.weight.iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            let p = self.proposal.data[idx];
            let moved = (share * w * change[idx]).clamp(-cap, cap);
            let v = (p + moved).clamp(-self.truncation, self.truncation);
            total += f64::from((v - p).abs());
            out.data[idx] = v;
        }
        let mean = if self.zone_cells > 0 {
            (total / self.zone_cells as f64) as f32
        } else {
            0.0
        };
        (out, mean)
    }

    /// Occupancy IoU of `result` with the proposal over the zone (`w > 0`; 1 when neither
    /// is occupied there): how much of the edit the user asked for the result keeps.
    fn zone_iou(&self, result: &Volume) -> f32 {
        crate::measure::iou_where_index(result, self.proposal, |idx| self.weight[idx] > 0.0) as f32
    }

    /// A preview for the model output `model_after`: the result the edit would give if it
    /// ended at this step (the same checks as [`Self::finish`], so a change the checks would
    /// refuse is never shown), without their log lines.
    pub fn preview(&self, model_after: &Volume) -> Volume {
        self.choose(model_after, false).volume
    }

    /// The result for the model's final output (see the module docs for the checks).
    pub fn finish(&self, model_after: &Volume) -> Composited {
        let Choice {
            volume,
            share,
            zone_cells,
            mean_change,
        } = self.choose(model_after, true);
        let flipped_cells = volume
            .data
            .iter()
            .zip(&self.proposal.data)
            .filter(|(a, b)| (**a < 0.0) != (**b < 0.0))
            .count();
        Composited {
            report: CompositeReport {
                mode: self.settings.mode,
                model_share: share,
                input_components: self.input_components,
                proposal_components: self.proposal_components,
                components: count_components(&volume, 0.0),
                flipped_cells,
                mean_change,
                zone_cells,
            },
            volume,
        }
    }

    /// The result for `model_after`: the largest share of the model's change that passes the
    /// checks (refusals logged when `log`). The report's measures are left to
    /// [`Self::finish`], so a preview pays only for the checks.
    fn choose(&self, model_after: &Volume, log: bool) -> Choice {
        let choice = |volume: Volume, share: f32, zone_cells: usize, mean_change: f32| Choice {
            volume,
            share,
            zone_cells,
            mean_change,
        };
        match self.settings.mode {
            CompositeMode::Geometry => choice(self.proposal.clone(), 0.0, 0, 0.0),
            CompositeMode::Model => {
                let volume = model_after.resampled(self.input.n);
                let n = volume.data.len();
                let mean = mean_abs_difference(&volume, self.proposal);
                choice(volume, 1.0, n, mean)
            }
            CompositeMode::Composite => {
                let change = self.change(model_after);
                for share in [1.0f32, 0.5, 0.25] {
                    let (volume, mean) = self.build(&change, share);
                    let components = count_components(&volume, 0.0);
                    let reaches = drags_held(&volume, self.proposal, self.ops);
                    let agreement = self.zone_iou(&volume);
                    if components <= self.proposal_components
                        && reaches
                        && agreement >= self.settings.min_zone_iou
                    {
                        return choice(volume, share, self.zone_cells, mean);
                    }
                    if log {
                        tracing::info!(
                            share,
                            components,
                            proposal = self.proposal_components,
                            reaches,
                            agreement,
                            "the model's change is refused at this share"
                        );
                    }
                }
                let (volume, mean) = self.build(&change, 0.0);
                choice(volume, 0.0, self.zone_cells, mean)
            }
        }
    }
}

/// The volume [`Compositor::choose`] picked, with the share and the zone it was built with.
struct Choice {
    volume: Volume,
    share: f32,
    zone_cells: usize,
    mean_change: f32,
}

fn mean_abs_difference(a: &Volume, b: &Volume) -> f32 {
    let total: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| f64::from((x - y).abs()))
        .sum();
    (total / a.data.len().max(1) as f64) as f32
}

/// The result of an edit in `settings.mode` (see the module docs). `input` and
/// `proposal_volume` are at the document's resolution; `model_before` and `model_after` at
/// the model's.
pub fn composite(
    input: &Volume,
    proposal_volume: &Volume,
    model_before: &Volume,
    model_after: &Volume,
    ops: &[Operation],
    truncation: f32,
    settings: &CompositeSettings,
) -> Result<Composited> {
    let compositor = Compositor::new(
        input,
        proposal_volume,
        model_before,
        ops,
        truncation,
        *settings,
    )?;
    Ok(compositor.finish(model_after))
}

#[cfg(test)]
mod tests;
