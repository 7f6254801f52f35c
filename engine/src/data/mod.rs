//! Training data: the model's representation of a shape, datasets, their caches and splits.
//!
//! - [`representation`]: TSDF <-> (coarse volume `[8, 16^3]`, fine details `[7, 32^3]`) for
//!   the default config, and per-channel [`Normalization`].
//! - [`split`]: the deterministic train/validation split by shape id.
//! - [`cache`]: the flat binary cache file of a prepared split.
//! - [`dataset`]: [`BenchDataset`], every ShapeNet bench (or ModelNet chair) converted once,
//!   cached, and served as candle batches.
//! - [`npy`]: numpy `.npy` / `.npy.gz` arrays and the ModelNet10 chairs stored that way.

pub mod cache;
pub mod dataset;
pub mod npy;
pub mod representation;
pub mod split;

pub use dataset::{BenchDataset, DatasetOptions, ShapeSplit};
pub use representation::{
    ChannelStats, Normalization, ShapeLayout, ShapeTensors, decode, encode, mirror_x,
};
pub use split::{CHAIR_VALIDATION_FRACTION, DEFAULT_VALIDATION_FRACTION, Split, is_validation};

/// `shared/data/<sub>` for tests, or `None` (after saying so) when it is absent; panics when
/// absent and `CNS_REQUIRE_DATA` is set.
#[cfg(test)]
pub(crate) fn test_data_dir(sub: &str) -> Option<std::path::PathBuf> {
    let dir =
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data")).join(sub);
    if dir.is_dir() {
        return Some(dir);
    }
    assert!(
        std::env::var_os("CNS_REQUIRE_DATA").is_none(),
        "CNS_REQUIRE_DATA is set but {} does not exist",
        dir.display()
    );
    println!("skipped: ../shared/data not found ({})", dir.display());
    None
}
