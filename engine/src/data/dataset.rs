//! Prepared training datasets: every shape converted once into the model's representation,
//! cached on disk, and served as candle batches.
//!
//! [`BenchDataset::prepare`] lists the source (a folder of ShapeNet bench binvox solids, or
//! with [`BenchDataset::prepare_chairs`] the ModelNet10 chair array), turns each shape into a
//! canonical TSDF (`voxel_frame` + `tsdf_from_voxels`) and then [`ShapeTensors`] (in parallel
//! with rayon; only the tensors are kept, so memory is bounded by the result plus one voxel
//! grid per thread), splits the shapes by id ([`split`]), computes per-channel
//! [`Normalization`] over the training split and writes one [`cache`] file per
//! split under `cache_dir/<key>/` (`train.bin`, `validation.bin`), the key hashing the settings
//! and the sorted ids with their file sizes. A later call with the same settings and shapes
//! loads those files instead ([`BenchDataset::from_cache`]); an unreadable, truncated or
//! mismatching cache is logged and rebuilt, never trusted.
//!
//! Memory: a record is `8 * 16^3 + 7 * 32^3` f32 (1.05 MB) for the default config, so the
//! 1713 benches take about 1.8 GB in memory and on disk (twice the training part with
//! `mirror_x`).
//!
//! Augmentation: with [`DatasetOptions::mirror_x`] the training split also holds every
//! training shape mirrored along x (world x is the bench's long axis), encoded from the
//! mirrored TSDF ([`mirror_x`], which equals the TSDF of the
//! mirrored voxels, see its test): records `0..n` are the shapes, `n..2n` their mirror
//! images in the same order. The validation split is never augmented.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use super::cache::{
    self, CACHE_FORMAT_VERSION, CacheHeader, CacheRecord, CacheSettings, data_checksum,
};
use super::npy;
use super::representation::RepresentationConfig;
use super::representation::{
    COARSE_CHANNELS, ChannelStats, DETAIL_BANDS, Normalization, ShapeLayout, ShapeTensors, encode,
    mirror_x,
};
use super::split::{self, DEFAULT_VALIDATION_FRACTION, Split};
use crate::geometry::Volume;
use crate::geometry::binvox::{VoxelGrid, read_binvox};
use crate::geometry::tsdf::{self, TsdfParams};
use crate::{Error, Result};

/// Source description recorded for the ShapeNet bench binvox folder.
pub const BENCH_SOURCE: &str = "shapenet-bench binvox";

/// Source description recorded for the ModelNet10 chair array.
pub const CHAIR_SOURCE: &str = "modelnet10-chair npy";

/// Progress callback: `(shapes done, shapes total)`.
pub type DatasetProgress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// How a dataset is prepared (all of it goes into the cache key).
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetOptions {
    /// Fraction of the shapes held out for validation, by id ([`split::is_validation`]).
    pub validation_fraction: f64,
    /// Also store every training shape mirrored along x (see the module docs).
    pub mirror_x: bool,
    /// Use only the first this many shapes (sorted by id), e.g. for quick experiments.
    pub max_shapes: Option<usize>,
}

impl DatasetOptions {
    /// The defaults for a category: the validation fraction that keeps at least 100 shapes
    /// held out ([`split::CHAIR_VALIDATION_FRACTION`] for `"chair"`, else
    /// [`DEFAULT_VALIDATION_FRACTION`]).
    pub fn for_category(category: &str) -> Self {
        Self {
            validation_fraction: if category == "chair" {
                split::CHAIR_VALIDATION_FRACTION
            } else {
                DEFAULT_VALIDATION_FRACTION
            },
            ..Self::default()
        }
    }
}

impl Default for DatasetOptions {
    fn default() -> Self {
        Self {
            validation_fraction: DEFAULT_VALIDATION_FRACTION,
            mirror_x: false,
            max_shapes: None,
        }
    }
}

/// One split of a prepared dataset: its records (shape tensors) in memory.
#[derive(Clone, Debug)]
pub struct ShapeSplit {
    split: Split,
    layout: ShapeLayout,
    records: Vec<CacheRecord>,
    ids: Vec<String>,
    data: Vec<f32>,
    coarse_norm: Normalization,
    fine_norm: Vec<Normalization>,
}

fn candle_err(e: candle_core::Error) -> Error {
    Error::from_candle("building a batch tensor", e)
}

impl ShapeSplit {
    /// Which split this is.
    pub fn split(&self) -> Split {
        self.split
    }

    /// Number of records (shapes, plus their mirror images when augmented).
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether the split holds no record.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// The shape id of every record (a mirror image repeats its shape's id).
    pub fn ids(&self) -> &[String] {
        &self.ids
    }

    /// Every record's id and whether it is a mirror image.
    pub fn records(&self) -> &[CacheRecord] {
        &self.records
    }

    /// Whether record `i` is a mirror image (false past the end).
    pub fn is_mirrored(&self, i: usize) -> bool {
        self.records.get(i).is_some_and(|r| r.mirrored)
    }

    /// The tensor sizes of every record.
    pub fn layout(&self) -> &ShapeLayout {
        &self.layout
    }

    fn record_len(&self) -> usize {
        self.layout.coarse_len() + self.layout.fine_len()
    }

    /// Record `i`'s raw (unnormalised) coarse volume, `[8, 16, 16, 16]` for the default
    /// config. Panics if `i >= len()`.
    pub fn coarse(&self, i: usize) -> &[f32] {
        let start = i * self.record_len();
        &self.data[start..start + self.layout.coarse_len()]
    }

    /// Record `i`'s raw fine details (every finer level, `[7, 32, 32, 32]` for the default
    /// config). Panics if `i >= len()`.
    pub fn fine(&self, i: usize) -> &[f32] {
        let start = i * self.record_len() + self.layout.coarse_len();
        &self.data[start..start + self.layout.fine_len()]
    }

    /// Record `i` as owned [`ShapeTensors`]. Panics if `i >= len()`.
    pub fn tensors(&self, i: usize) -> ShapeTensors {
        ShapeTensors {
            coarse: self.coarse(i).to_vec(),
            fine_details: self.fine(i).to_vec(),
        }
    }

    /// Normalisation of the coarse channels (the training split's statistics).
    pub fn coarse_norm(&self) -> &Normalization {
        &self.coarse_norm
    }

    /// Normalisation of each finer level's channels (the training split's statistics).
    pub fn fine_norm(&self) -> &[Normalization] {
        &self.fine_norm
    }

    fn check_indices(&self, indices: &[usize]) -> Result<()> {
        if indices.is_empty() {
            return Err(Error::Invalid("a batch needs at least one index".into()));
        }
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(Error::Invalid(format!(
                "batch index {bad} is out of range for the {} split of {} records",
                self.split.name(),
                self.len()
            )));
        }
        Ok(())
    }

    /// The coarse volumes of `indices` as a `[b, 8, s, s, s]` tensor (`s = 16` by default),
    /// normalised with [`ShapeSplit::coarse_norm`] when `normalized`.
    pub fn coarse_batch(
        &self,
        indices: &[usize],
        normalized: bool,
        device: &Device,
    ) -> Result<Tensor> {
        self.coarse_batch_by(indices, normalized.then_some(&self.coarse_norm), device)
    }

    /// [`Self::coarse_batch`] normalised with `norm` (e.g. a trained model's statistics in
    /// place of this split's), or not at all.
    pub fn coarse_batch_by(
        &self,
        indices: &[usize],
        norm: Option<&Normalization>,
        device: &Device,
    ) -> Result<Tensor> {
        self.check_indices(indices)?;
        let mut out = Vec::with_capacity(indices.len() * self.layout.coarse_len());
        for &i in indices {
            out.extend_from_slice(self.coarse(i));
        }
        if let Some(norm) = norm {
            norm.normalize(&mut out, self.layout.coarse_channel_len())?;
        }
        let s = self.layout.coarse_size;
        Tensor::from_vec(out, (indices.len(), COARSE_CHANNELS, s, s, s), device).map_err(candle_err)
    }

    /// The normalised coarse volumes of `indices`, `[b, 8, 16, 16, 16]` by default: the
    /// diffusion's `x0` (undo with `coarse_norm().denormalize_tensor`).
    pub fn batch(&self, indices: &[usize], device: &Device) -> Result<Tensor> {
        self.coarse_batch(indices, true, device)
    }

    /// Finer level `level` (0 = the level just below the coarse volume) of `indices` as a
    /// `[b, 7, s, s, s]` tensor, normalised with that level's statistics when `normalized`.
    pub fn fine_level_batch(
        &self,
        indices: &[usize],
        level: usize,
        normalized: bool,
        device: &Device,
    ) -> Result<Tensor> {
        let norm = if normalized {
            Some(self.fine_norm.get(level).ok_or_else(|| {
                Error::Invalid(format!(
                    "fine level {level} does not exist: the representation has {} finer levels",
                    self.layout.fine_levels()
                ))
            })?)
        } else {
            None
        };
        self.fine_level_batch_by(indices, level, norm, device)
    }

    /// [`Self::fine_level_batch`] normalised with `norm`, or not at all.
    pub fn fine_level_batch_by(
        &self,
        indices: &[usize],
        level: usize,
        norm: Option<&Normalization>,
        device: &Device,
    ) -> Result<Tensor> {
        self.check_indices(indices)?;
        let Some(range) = self.layout.fine_range(level) else {
            return Err(Error::Invalid(format!(
                "fine level {level} does not exist: the representation has {} finer levels",
                self.layout.fine_levels()
            )));
        };
        let mut out = Vec::with_capacity(indices.len() * range.len());
        for &i in indices {
            out.extend_from_slice(&self.fine(i)[range.clone()]);
        }
        let s = self.layout.fine_sizes[level];
        if let Some(norm) = norm {
            norm.normalize(&mut out, s.pow(3))?;
        }
        Tensor::from_vec(out, (indices.len(), DETAIL_BANDS, s, s, s), device).map_err(candle_err)
    }

    /// The normalised detail decoder targets of `indices`: level `L-1`'s bands,
    /// `[b, 7, 32, 32, 32]` for the default config.
    pub fn fine_batch(&self, indices: &[usize], device: &Device) -> Result<Tensor> {
        self.fine_level_batch(indices, 0, true, device)
    }
}

/// A prepared dataset: the training and validation splits and their normalisation.
#[derive(Clone, Debug)]
pub struct BenchDataset {
    settings: CacheSettings,
    key: String,
    folder: PathBuf,
    from_cache: bool,
    train: ShapeSplit,
    validation: ShapeSplit,
}

/// One shape of a source: its id, what identifies its data, and where the source finds it.
struct ShapeEntry {
    id: String,
    fingerprint: u64,
    index: usize,
}

/// Produces TSDFs of a source's shapes by index.
trait TsdfSource: Sync {
    fn tsdf(&self, index: usize, params: &TsdfParams) -> Result<Volume>;
}

struct BinvoxFiles {
    files: Vec<PathBuf>,
}

impl TsdfSource for BinvoxFiles {
    fn tsdf(&self, index: usize, params: &TsdfParams) -> Result<Volume> {
        let path = self
            .files
            .get(index)
            .ok_or_else(|| Error::Invalid(format!("no shape {index}")))?;
        let grid = read_binvox(path)?;
        let frame = tsdf::voxel_frame(&grid)
            .ok_or_else(|| Error::import(path, "binvox solid has no occupied voxel"))?;
        tsdf::tsdf_from_voxels(&grid, &frame, params)
            .map_err(|e| Error::import(path, e.to_string()))
    }
}

struct ChairGrids {
    path: PathBuf,
    grids: Vec<VoxelGrid>,
}

impl TsdfSource for ChairGrids {
    fn tsdf(&self, index: usize, params: &TsdfParams) -> Result<Volume> {
        let grid = self
            .grids
            .get(index)
            .ok_or_else(|| Error::import(&self.path, format!("no chair {index}")))?;
        npy::chair_tsdf(&self.path, index, grid, params)
    }
}

/// The `*.binvox` files of `dir`, sorted by id (file stem).
fn list_binvox(dir: &Path) -> Result<Vec<(String, PathBuf, u64)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        if !path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("binvox"))
        {
            continue;
        }
        let Some(id) = path.file_stem().and_then(|s| s.to_str()).map(String::from) else {
            continue;
        };
        let size = entry.metadata().map_err(|e| Error::io(&path, e))?.len();
        out.push((id, path, size));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

impl BenchDataset {
    /// Prepares the binvox solids of `data_dir` (e.g. `../shared/data/shapenet-bench`) with
    /// the default [`DatasetOptions`], caching under `cache_dir` (see the module docs).
    pub fn prepare(
        data_dir: &Path,
        cache_dir: &Path,
        cfg: &RepresentationConfig,
        progress: DatasetProgress<'_>,
    ) -> Result<Self> {
        Self::prepare_with(
            data_dir,
            cache_dir,
            cfg,
            &DatasetOptions::default(),
            progress,
        )
    }

    /// [`BenchDataset::prepare`] with explicit options.
    pub fn prepare_with(
        data_dir: &Path,
        cache_dir: &Path,
        cfg: &RepresentationConfig,
        options: &DatasetOptions,
        progress: DatasetProgress<'_>,
    ) -> Result<Self> {
        let files = list_binvox(data_dir)?;
        if files.is_empty() {
            return Err(Error::import(data_dir, "folder holds no .binvox file"));
        }
        let shapes = files
            .iter()
            .enumerate()
            .map(|(index, (id, _, size))| ShapeEntry {
                id: id.clone(),
                fingerprint: *size,
                index,
            })
            .collect();
        let paths = files.into_iter().map(|(_, p, _)| p).collect();
        prepare_impl(
            BENCH_SOURCE,
            shapes,
            cache_dir,
            cfg,
            options,
            progress,
            || Ok(BinvoxFiles { files: paths }),
        )
    }

    /// Prepares the ModelNet10 chairs of an occupancy array (`chair.npy.gz`, see
    /// [`npy::chair_grids`]); ids are `chair_0001`, ... (the index in the array), empty chairs
    /// are left out. The array is read even when the cache is valid (about a second).
    pub fn prepare_chairs(
        npy_path: &Path,
        cache_dir: &Path,
        cfg: &RepresentationConfig,
        options: &DatasetOptions,
        progress: DatasetProgress<'_>,
    ) -> Result<Self> {
        let grids = npy::chair_grids(npy_path)?;
        let size = std::fs::metadata(npy_path)
            .map_err(|e| Error::io(npy_path, e))?
            .len();
        let shapes: Vec<ShapeEntry> = grids
            .iter()
            .enumerate()
            .filter(|(_, g)| g.occupied.iter().any(|&v| v))
            .map(|(index, _)| ShapeEntry {
                id: format!("chair_{index:04}"),
                fingerprint: size,
                index,
            })
            .collect();
        if shapes.is_empty() {
            return Err(Error::import(npy_path, "array holds no non-empty chair"));
        }
        prepare_impl(
            CHAIR_SOURCE,
            shapes,
            cache_dir,
            cfg,
            options,
            progress,
            || {
                Ok(ChairGrids {
                    path: npy_path.to_path_buf(),
                    grids,
                })
            },
        )
    }

    /// Opens a prepared cache folder (`cache_dir/<key>`) without its source data.
    ///
    /// Fails with an error naming the file if either split file is missing, truncated,
    /// corrupt, or the two do not belong together.
    pub fn open(folder: &Path) -> Result<Self> {
        load_folder(folder, None)
    }

    /// The settings the dataset was prepared with.
    pub fn settings(&self) -> &CacheSettings {
        &self.settings
    }

    /// The representation of every record.
    pub fn representation(&self) -> &RepresentationConfig {
        &self.settings.representation
    }

    /// The cache key (name of the cache folder).
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The cache folder holding `train.bin` and `validation.bin`.
    pub fn cache_folder(&self) -> &Path {
        &self.folder
    }

    /// Whether this dataset was loaded from an existing cache (rather than computed).
    pub fn from_cache(&self) -> bool {
        self.from_cache
    }

    /// The training split.
    pub fn train(&self) -> &ShapeSplit {
        &self.train
    }

    /// The validation split.
    pub fn validation(&self) -> &ShapeSplit {
        &self.validation
    }

    /// The split `split`.
    pub fn split(&self, split: Split) -> &ShapeSplit {
        match split {
            Split::Train => &self.train,
            Split::Validation => &self.validation,
        }
    }

    /// Normalisation of the coarse channels, over the training split's (unmirrored) shapes.
    pub fn coarse_norm(&self) -> &Normalization {
        &self.train.coarse_norm
    }

    /// Normalisation of each finer level's channels, over the same shapes.
    pub fn fine_norm(&self) -> &[Normalization] {
        &self.train.fine_norm
    }

    /// Number of distinct shapes in both splits (mirror images not counted).
    pub fn shape_count(&self) -> usize {
        self.train.records.iter().filter(|r| !r.mirrored).count() + self.validation.len()
    }
}

fn split_file(folder: &Path, split: Split) -> PathBuf {
    folder.join(format!("{}.bin", split.name()))
}

/// The records each split should hold.
fn expected_records(
    shapes: &[ShapeEntry],
    options: &DatasetOptions,
) -> (Vec<usize>, Vec<usize>, Vec<CacheRecord>, Vec<CacheRecord>) {
    let (val_idx, train_idx): (Vec<usize>, Vec<usize>) = (0..shapes.len())
        .partition(|&k| split::is_validation(&shapes[k].id, options.validation_fraction));
    let record = |k: &usize, mirrored| CacheRecord {
        id: shapes[*k].id.clone(),
        mirrored,
    };
    let mut train: Vec<CacheRecord> = train_idx.iter().map(|k| record(k, false)).collect();
    if options.mirror_x {
        train.extend(train_idx.iter().map(|k| record(k, true)));
    }
    let val = val_idx.iter().map(|k| record(k, false)).collect();
    (train_idx, val_idx, train, val)
}

fn prepare_impl<S: TsdfSource>(
    source_name: &str,
    mut shapes: Vec<ShapeEntry>,
    cache_dir: &Path,
    cfg: &RepresentationConfig,
    options: &DatasetOptions,
    progress: DatasetProgress<'_>,
    make_source: impl FnOnce() -> Result<S>,
) -> Result<BenchDataset> {
    if !(0.0..=1.0).contains(&options.validation_fraction) {
        return Err(Error::Invalid(format!(
            "validation fraction {} is outside 0..=1",
            options.validation_fraction
        )));
    }
    let layout = ShapeLayout::new(cfg)?;
    shapes.sort_by(|a, b| a.id.cmp(&b.id));
    if let Some(w) = shapes.windows(2).find(|w| w[0].id == w[1].id) {
        return Err(Error::Invalid(format!(
            "shape id '{}' appears twice",
            w[0].id
        )));
    }
    if let Some(max) = options.max_shapes {
        shapes.truncate(max);
    }
    if shapes.is_empty() {
        return Err(Error::Invalid("the dataset would hold no shape".into()));
    }
    let settings = CacheSettings {
        source: source_name.to_string(),
        representation: cfg.clone(),
        validation_fraction: options.validation_fraction,
        mirror_x: options.mirror_x,
    };
    let fingerprints: Vec<(String, u64)> = shapes
        .iter()
        .map(|s| (s.id.clone(), s.fingerprint))
        .collect();
    let key = cache::cache_key(&settings, &fingerprints)?;
    let folder = cache_dir.join(&key);
    let (train_idx, val_idx, train_records, val_records) = expected_records(&shapes, options);

    if split_file(&folder, Split::Train).exists() || split_file(&folder, Split::Validation).exists()
    {
        match load_folder(&folder, Some((&settings, &train_records, &val_records))) {
            Ok(ds) => {
                tracing::info!("loaded dataset cache {}", folder.display());
                return Ok(ds);
            }
            Err(e) => tracing::warn!("rebuilding the dataset cache: {e}"),
        }
    }

    let source = make_source()?;
    let params = cfg.tsdf_params(cfg.resolution);
    let rec = layout.coarse_len() + layout.fine_len();
    let total = shapes.len();
    let done = AtomicUsize::new(0);
    let tick = || progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
    let encode_one = |k: usize, out: &mut [f32], mirrored_out: Option<&mut [f32]>| -> Result<()> {
        let v = source.tsdf(shapes[k].index, &params)?;
        write_record(out, &encode(&v, cfg)?);
        if let Some(m) = mirrored_out {
            write_record(m, &encode(&mirror_x(&v), cfg)?);
        }
        tick();
        Ok(())
    };

    let mut train_data = vec![0f32; train_records.len() * rec];
    let mut val_data = vec![0f32; val_records.len() * rec];
    let n_train = train_idx.len();
    {
        let (orig, mirrored) = train_data.split_at_mut(n_train * rec);
        if options.mirror_x {
            orig.par_chunks_mut(rec)
                .zip(mirrored.par_chunks_mut(rec))
                .zip(train_idx.par_iter())
                .try_for_each(|((o, m), &k)| encode_one(k, o, Some(m)))?;
        } else {
            orig.par_chunks_mut(rec)
                .zip(train_idx.par_iter())
                .try_for_each(|(o, &k)| encode_one(k, o, None))?;
        }
    }
    val_data
        .par_chunks_mut(rec)
        .zip(val_idx.par_iter())
        .try_for_each(|(o, &k)| encode_one(k, o, None))?;

    let (coarse_norm, fine_norm) = statistics(&train_data[..n_train * rec], &layout);
    let header = |split, records: Vec<CacheRecord>, data: &[f32]| CacheHeader {
        format_version: CACHE_FORMAT_VERSION,
        key: key.clone(),
        split,
        settings: settings.clone(),
        coarse_shape: layout.coarse_shape(),
        fine_shapes: (0..layout.fine_levels())
            .filter_map(|k| layout.fine_shape(k))
            .collect(),
        record_len: rec,
        coarse_norm: coarse_norm.clone(),
        fine_norm: fine_norm.clone(),
        records,
        data_checksum: data_checksum(data),
    };
    std::fs::create_dir_all(&folder).map_err(|e| Error::io(&folder, e))?;
    let train_header = header(Split::Train, train_records, &train_data);
    let val_header = header(Split::Validation, val_records, &val_data);
    cache::write_split_file(
        &split_file(&folder, Split::Validation),
        &val_header,
        &val_data,
    )?;
    cache::write_split_file(
        &split_file(&folder, Split::Train),
        &train_header,
        &train_data,
    )?;
    Ok(BenchDataset {
        settings,
        key,
        folder,
        from_cache: false,
        train: make_split(train_header, train_data, layout.clone()),
        validation: make_split(val_header, val_data, layout),
    })
}

fn write_record(out: &mut [f32], t: &ShapeTensors) {
    let (coarse, fine) = out.split_at_mut(t.coarse.len());
    coarse.copy_from_slice(&t.coarse);
    fine.copy_from_slice(&t.fine_details);
}

/// Per-channel statistics of the records in `data` (coarse, then each finer level).
fn statistics(data: &[f32], layout: &ShapeLayout) -> (Normalization, Vec<Normalization>) {
    let rec = layout.coarse_len() + layout.fine_len();
    let levels = layout.fine_levels();
    let empty = || {
        (
            ChannelStats::new(COARSE_CHANNELS),
            vec![ChannelStats::new(DETAIL_BANDS); levels],
        )
    };
    let (coarse, fine) = data
        .par_chunks(rec)
        .fold(empty, |(mut c, mut f), record| {
            let (rc, rf) = record.split_at(layout.coarse_len());
            c.add_sample(rc);
            for (k, stats) in f.iter_mut().enumerate() {
                if let Some(range) = layout.fine_range(k) {
                    stats.add_sample(&rf[range]);
                }
            }
            (c, f)
        })
        .reduce(empty, |(c, f), (c2, f2)| {
            let f = f.into_iter().zip(&f2).map(|(a, b)| a.merge(b)).collect();
            (c.merge(&c2), f)
        });
    (
        coarse.finish(),
        fine.iter().map(ChannelStats::finish).collect(),
    )
}

fn make_split(header: CacheHeader, data: Vec<f32>, layout: ShapeLayout) -> ShapeSplit {
    let ids = header.records.iter().map(|r| r.id.clone()).collect();
    ShapeSplit {
        split: header.split,
        layout,
        records: header.records,
        ids,
        data,
        coarse_norm: header.coarse_norm,
        fine_norm: header.fine_norm,
    }
}

/// Loads both split files of `folder`, checking them against each other and, if given,
/// against the expected settings and records.
fn load_folder(
    folder: &Path,
    expected: Option<(&CacheSettings, &[CacheRecord], &[CacheRecord])>,
) -> Result<BenchDataset> {
    let train_path = split_file(folder, Split::Train);
    let val_path = split_file(folder, Split::Validation);
    // Headers first: a mismatch costs no data read.
    let headers = [
        cache::read_split_header(&train_path)?,
        cache::read_split_header(&val_path)?,
    ];
    let layout = ShapeLayout::new(&headers[0].settings.representation)
        .map_err(|e| Error::import(&train_path, e.to_string()))?;
    let fine_shapes: Vec<[usize; 4]> = (0..layout.fine_levels())
        .filter_map(|k| layout.fine_shape(k))
        .collect();
    for (header, (path, split)) in headers
        .iter()
        .zip([(&train_path, Split::Train), (&val_path, Split::Validation)])
    {
        let mismatch = |what: &str| {
            Err(Error::import(
                path,
                format!("cache file does not match its dataset: {what}"),
            ))
        };
        if header.split != split {
            return mismatch(&format!("it holds the {} split", header.split.name()));
        }
        if header.key != headers[0].key || header.settings != headers[0].settings {
            return mismatch("the two split files come from different preparations");
        }
        if header.coarse_norm != headers[0].coarse_norm || header.fine_norm != headers[0].fine_norm
        {
            return mismatch("the two split files have different normalisation statistics");
        }
        if header.coarse_shape != layout.coarse_shape() || header.fine_shapes != fine_shapes {
            return mismatch("its tensor shapes do not fit its representation");
        }
        if header.coarse_norm.channels() != COARSE_CHANNELS
            || header.coarse_norm.std.len() != COARSE_CHANNELS
            || header.fine_norm.len() != layout.fine_levels()
            || header
                .fine_norm
                .iter()
                .any(|n| n.channels() != DETAIL_BANDS || n.std.len() != DETAIL_BANDS)
        {
            return mismatch("its normalisation statistics have the wrong channel counts");
        }
        if let Some((settings, train, val)) = expected {
            if &header.settings != settings {
                return mismatch("it was built with other settings");
            }
            let records = if split == Split::Train { train } else { val };
            if header.records != records {
                return mismatch("it holds other shapes");
            }
        }
    }
    let (train_header, train_data) = cache::read_split_file(&train_path)?;
    let (val_header, val_data) = cache::read_split_file(&val_path)?;
    if train_header != headers[0] || val_header != headers[1] {
        return Err(Error::import(
            folder,
            "cache files changed while being read",
        ));
    }
    Ok(BenchDataset {
        settings: train_header.settings.clone(),
        key: train_header.key.clone(),
        folder: folder.to_path_buf(),
        from_cache: true,
        train: make_split(train_header, train_data, layout.clone()),
        validation: make_split(val_header, val_data, layout),
    })
}

#[cfg(test)]
mod tests;
