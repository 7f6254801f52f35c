//! What the familiarity examples (`fit_sweep`, `familiarity_sweep`) share: their flags, the
//! model and its prior, and the shapes they measure: every validation bench of
//! `shapenet-bench` (decoded from the dataset cache, as `cns-edit fit-limits` loads it), then
//! named meshes (the limits test's odd shapes, [`odd_shapes`]) at the editor's 128^3.

use std::path::PathBuf;

use cns_edit_engine::candle_core::Device;
use cns_edit_engine::data::{BenchDataset, DatasetOptions, representation};
use cns_edit_engine::geometry::import::LoadedShape;
use cns_edit_engine::geometry::{TriMesh, Volume, pipeline, primitives};
use cns_edit_engine::model::prior::LatentPrior;
use cns_edit_engine::model::weights::ShapeModel;
use glam::Vec3;

pub type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// The editor's document resolution for an opened mesh.
const DOCUMENT_RESOLUTION: usize = 128;

/// The command line: `flag("--name")` is the value after `--name`.
pub struct Args(Vec<String>);

impl Args {
    pub fn new() -> Self {
        Self(std::env::args().collect())
    }

    pub fn flag(&self, name: &str) -> Option<String> {
        self.0
            .iter()
            .position(|a| a == name)
            .and_then(|i| self.0.get(i + 1))
            .cloned()
    }
}

/// The shapes a bench model must call unfamiliar (the limits test's meshes).
pub fn odd_shapes() -> Vec<(&'static str, TriMesh)> {
    vec![
        ("torus", primitives::torus(Vec3::ZERO, 0.6, 0.25, 48, 24)),
        ("airplane", primitives::airplane()),
        ("gear", primitives::gear()),
    ]
}

/// The model of `--model` (default: the shipped bench model), its prior, and the shapes:
/// the first `--max` validation benches of `--data` (cache `--cache`), each `(None, TSDF)`,
/// then `named` as `(Some(name), TSDF)`.
pub struct FitShapes {
    pub device: Device,
    pub model: ShapeModel,
    pub prior: LatentPrior,
    /// How many validation benches lead `shapes`.
    pub count: usize,
    pub shapes: Vec<(Option<&'static str>, Volume)>,
}

impl FitShapes {
    pub fn load(args: &Args, named: Vec<(&'static str, TriMesh)>) -> Res<Self> {
        let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
        let model_dir = args
            .flag("--model")
            .map_or_else(|| root.join("assets/models/bench"), PathBuf::from);
        let data = args
            .flag("--data")
            .map_or_else(|| root.join("../shared/data"), PathBuf::from);
        let cache = args.flag("--cache").map_or_else(
            || {
                PathBuf::from(std::env::var("HOME").unwrap_or_else(|_| ".".into()))
                    .join(".cache/cns-edit")
            },
            PathBuf::from,
        );
        let max = args.flag("--max").map(|v| v.parse::<usize>()).transpose()?;

        let device = Device::Cpu;
        let model = ShapeModel::load(&model_dir, &device)?;
        let prior = LatentPrior::load(&model_dir)?;
        let rep = model.config.representation.clone();
        let dataset = BenchDataset::prepare_with(
            &data.join("shapenet-bench"),
            &cache,
            &rep,
            &DatasetOptions::for_category(&model.config.category),
            &|_, _| {},
        )?;
        let split = dataset.validation();
        let count = max.unwrap_or(split.len()).min(split.len());
        let mut shapes = Vec::with_capacity(count + named.len());
        for i in 0..count {
            let volume = representation::decode(split.coarse(i), Some(split.fine(i)), &rep)?;
            shapes.push((None, volume));
        }
        let params = rep.tsdf_params(DOCUMENT_RESOLUTION);
        for (name, mesh) in named {
            let framed = pipeline::shape_tsdf(&LoadedShape::Mesh(mesh), &params, &|_, _| {})?;
            shapes.push((Some(name), framed.volume));
        }
        Ok(Self {
            device,
            model,
            prior,
            count,
            shapes,
        })
    }
}
