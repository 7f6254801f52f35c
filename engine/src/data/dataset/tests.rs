//! Tests of the `dataset` module.

use super::*;
use crate::data::representation::decode;
use crate::data::test_data_dir;
use crate::geometry::binvox::write_binvox;
use glam::Vec3;

/// A few boxy "benches" on a 24^3 grid, different per index.
fn synthetic_dataset(dir: &Path, count: usize) -> Vec<String> {
    let dim = 24;
    (0..count)
        .map(|s| {
            let mut grid = VoxelGrid::new([dim; 3], Vec3::splat(-0.5), 1.0);
            for x in 2..(14 + s % 8) {
                for y in 1..(6 + s % 5) {
                    for z in (3 + s % 3)..(10 + s % 4) {
                        // A seat slab and one leg at the low-x end: asymmetric in x.
                        if y >= 4 || x < 4 {
                            grid.set(x, y, z, true);
                        }
                    }
                }
            }
            let id = format!("shape{s:02}");
            write_binvox(&grid, &dir.join(format!("{id}.binvox"))).unwrap();
            id
        })
        .collect()
}

fn small_cfg() -> RepresentationConfig {
    RepresentationConfig {
        resolution: 32,
        ..RepresentationConfig::default()
    }
}

#[test]
fn prepare_caches_reuses_and_invalidates() {
    let data = tempfile::tempdir().unwrap();
    let cache = tempfile::tempdir().unwrap();
    let ids = synthetic_dataset(data.path(), 12);
    let cfg = small_cfg();
    let options = DatasetOptions {
        validation_fraction: 0.3,
        ..DatasetOptions::default()
    };
    let calls = AtomicUsize::new(0);
    let progress = |done: usize, total: usize| {
        assert!(done <= total);
        calls.fetch_add(1, Ordering::Relaxed);
    };
    let a =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress).unwrap();
    assert!(!a.from_cache());
    assert_eq!(calls.load(Ordering::Relaxed), 12);
    assert_eq!(a.train().len() + a.validation().len(), 12);
    assert_eq!(a.shape_count(), 12);
    assert!(!a.validation().is_empty() && !a.train().is_empty());
    for id in a.validation().ids() {
        assert!(split::is_validation(id, 0.3));
    }
    let mut all: Vec<String> = a.train().ids().to_vec();
    all.extend(a.validation().ids().iter().cloned());
    all.sort();
    assert_eq!(all, ids);
    assert_eq!(a.cache_folder(), cache.path().join(a.key()));
    assert_eq!(a.train().coarse(0).len(), 8 * 8 * 8 * 8);
    assert_eq!(a.train().fine(0).len(), 7 * 16 * 16 * 16);

    // The stored tensors are the encoding of the shape's TSDF.
    let id = &a.validation().ids()[0];
    let src = BinvoxFiles {
        files: vec![data.path().join(format!("{id}.binvox"))],
    };
    let v = src.tsdf(0, &cfg.tsdf_params(cfg.resolution)).unwrap();
    let t = encode(&v, &cfg).unwrap();
    assert_eq!(a.validation().tensors(0), t);
    let back = decode(a.validation().coarse(0), Some(a.validation().fine(0)), &cfg).unwrap();
    assert!(crate::measure::iou(&v, &back) > 0.999);

    // Normalised training data has zero mean and unit variance per channel.
    let all_train: Vec<usize> = (0..a.train().len()).collect();
    let x = a.train().batch(&all_train, &Device::Cpu).unwrap();
    assert_eq!(x.dims(), &[a.train().len(), 8, 8, 8, 8]);
    let mean = x
        .mean_keepdim(0)
        .unwrap()
        .mean_keepdim(2)
        .unwrap()
        .mean_keepdim(3)
        .unwrap();
    let mean: Vec<f32> = mean
        .mean_keepdim(4)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert!(mean.iter().all(|m| m.abs() < 1e-3), "{mean:?}");
    let f = a.train().fine_batch(&[0, 1], &Device::Cpu).unwrap();
    assert_eq!(f.dims(), &[2, 7, 16, 16, 16]);
    let raw = a.train().coarse_batch(&[1], false, &Device::Cpu).unwrap();
    let raw: Vec<f32> = raw.flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(raw, a.train().coarse(1));
    assert!(a.train().batch(&[99], &Device::Cpu).is_err());
    assert!(a.train().batch(&[], &Device::Cpu).is_err());
    assert!(
        a.train()
            .fine_level_batch(&[0], 1, true, &Device::Cpu)
            .is_err()
    );

    // Second call: from the cache, same data.
    calls.store(0, Ordering::Relaxed);
    let b =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress).unwrap();
    assert!(b.from_cache());
    assert_eq!(calls.load(Ordering::Relaxed), 0);
    assert_eq!(b.key(), a.key());
    assert_eq!(b.train().data, a.train().data);
    assert_eq!(b.validation().records(), a.validation().records());
    assert_eq!(b.coarse_norm(), a.coarse_norm());
    assert_eq!(b.fine_norm(), a.fine_norm());
    let opened = BenchDataset::open(a.cache_folder()).unwrap();
    assert_eq!(opened.train().data, a.train().data);

    // Other settings: another cache folder.
    let cfg2 = RepresentationConfig {
        truncation: 0.08,
        ..small_cfg()
    };
    let c =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg2, &options, &progress).unwrap();
    assert!(!c.from_cache());
    assert_ne!(c.key(), a.key());
    // Another file: another folder; the existing shapes keep their split.
    synthetic_dataset(data.path(), 13);
    let d =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress).unwrap();
    assert!(!d.from_cache());
    assert_eq!(d.shape_count(), 13);
    for id in a.validation().ids() {
        assert!(d.validation().ids().contains(id));
    }
    std::fs::remove_file(data.path().join("shape12.binvox")).unwrap();

    // A truncated cache file is rebuilt, and `open` names the file.
    let train_file = a.cache_folder().join("train.bin");
    let bytes = std::fs::read(&train_file).unwrap();
    std::fs::write(&train_file, &bytes[..bytes.len() / 2]).unwrap();
    let msg = BenchDataset::open(a.cache_folder())
        .unwrap_err()
        .to_string();
    assert!(msg.contains("train.bin"), "{msg}");
    let e =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress).unwrap();
    assert!(!e.from_cache());
    assert_eq!(e.train().data, a.train().data);
    // Garbage is rebuilt too; a missing split file as well.
    std::fs::write(a.cache_folder().join("validation.bin"), b"garbage").unwrap();
    let f =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress).unwrap();
    assert!(!f.from_cache());
    std::fs::remove_file(a.cache_folder().join("validation.bin")).unwrap();
    let g =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress).unwrap();
    assert!(!g.from_cache());
    assert!(
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &progress)
            .unwrap()
            .from_cache()
    );
}

#[test]
fn mirror_augmentation_stores_mirrored_tsdf_encodings() {
    let data = tempfile::tempdir().unwrap();
    let cache = tempfile::tempdir().unwrap();
    synthetic_dataset(data.path(), 5);
    let cfg = small_cfg();
    let options = DatasetOptions {
        validation_fraction: 0.0,
        mirror_x: true,
        max_shapes: Some(4),
    };
    let ds =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &options, &|_, _| {}).unwrap();
    let train = ds.train();
    assert_eq!(train.len(), 8);
    assert!(ds.validation().is_empty());
    assert_eq!(ds.shape_count(), 4);
    for i in 0..4 {
        assert!(!train.is_mirrored(i) && train.is_mirrored(i + 4));
        assert_eq!(train.ids()[i], train.ids()[i + 4]);
        let v = decode(train.coarse(i), Some(train.fine(i)), &cfg).unwrap();
        let m = decode(train.coarse(i + 4), Some(train.fine(i + 4)), &cfg).unwrap();
        let err = crate::wavelet::Array3::from(&mirror_x(&v))
            .max_abs_diff(&crate::wavelet::Array3::from(&m));
        assert!(err < 1e-4, "{err}");
        assert!(crate::measure::iou(&v, &m) < 0.99, "shapes are asymmetric");
    }
    // Statistics are over the unmirrored shapes only.
    let (c, _) = statistics(&train.data[..4 * train.record_len()], train.layout());
    assert_eq!(&c, ds.coarse_norm());
    // Without augmentation: a different cache.
    let plain = DatasetOptions {
        mirror_x: false,
        ..options
    };
    let ds2 =
        BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &plain, &|_, _| {}).unwrap();
    assert!(!ds2.from_cache());
    assert_eq!(ds2.train().len(), 4);
    assert_eq!(ds2.coarse_norm(), ds.coarse_norm());
}

#[test]
fn bad_sources_are_errors() {
    let data = tempfile::tempdir().unwrap();
    let cache = tempfile::tempdir().unwrap();
    let cfg = small_cfg();
    let msg = BenchDataset::prepare(data.path(), cache.path(), &cfg, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(msg.contains("no .binvox"), "{msg}");
    synthetic_dataset(data.path(), 3);
    std::fs::write(data.path().join("broken.binvox"), b"#binvox 1\ndim 2 2 2\n").unwrap();
    let msg = BenchDataset::prepare(data.path(), cache.path(), &cfg, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(msg.contains("broken.binvox"), "{msg}");
    let empty = VoxelGrid::new([4; 3], Vec3::ZERO, 1.0);
    std::fs::remove_file(data.path().join("broken.binvox")).unwrap();
    write_binvox(&empty, &data.path().join("empty.binvox")).unwrap();
    let msg = BenchDataset::prepare(data.path(), cache.path(), &cfg, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(msg.contains("empty.binvox"), "{msg}");
    let bad = DatasetOptions {
        validation_fraction: 1.5,
        ..DatasetOptions::default()
    };
    assert!(BenchDataset::prepare_with(data.path(), cache.path(), &cfg, &bad, &|_, _| {}).is_err());
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn real_benches_prepare_small_subset() {
    let Some(dir) = test_data_dir("shapenet-bench") else {
        return;
    };
    let cache = tempfile::tempdir().unwrap();
    let cfg = RepresentationConfig::default();
    let options = DatasetOptions {
        max_shapes: Some(24),
        ..DatasetOptions::default()
    };
    let start = std::time::Instant::now();
    let ds = BenchDataset::prepare_with(&dir, cache.path(), &cfg, &options, &|_, _| {}).unwrap();
    let secs = start.elapsed().as_secs_f64();
    assert_eq!(ds.shape_count(), 24);
    let x = ds.train().batch(&[0, 1, 2], &Device::Cpu).unwrap();
    assert_eq!(x.dims(), &[3, 8, 16, 16, 16]);
    let f = ds.train().fine_batch(&[0], &Device::Cpu).unwrap();
    assert_eq!(f.dims(), &[1, 7, 32, 32, 32]);
    println!(
        "24 benches prepared in {secs:.1} s; coarse mean {:?} std {:?}",
        ds.coarse_norm().mean,
        ds.coarse_norm().std
    );
}

#[test]
fn categories_hold_out_their_own_fraction() {
    assert_eq!(
        DatasetOptions::for_category("chair").validation_fraction,
        split::CHAIR_VALIDATION_FRACTION
    );
    assert_eq!(
        DatasetOptions::for_category("bench"),
        DatasetOptions::default()
    );
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn chairs_prepare_small_subset() {
    let Some(dir) = test_data_dir("modelnet10-chair") else {
        return;
    };
    let cache = tempfile::tempdir().unwrap();
    let cfg = RepresentationConfig::default();
    let options = DatasetOptions {
        max_shapes: Some(10),
        ..DatasetOptions::default()
    };
    let path = dir.join("chair.npy.gz");
    let ds = BenchDataset::prepare_chairs(&path, cache.path(), &cfg, &options, &|_, _| {}).unwrap();
    assert_eq!(ds.shape_count(), 10);
    assert_eq!(ds.settings().source, CHAIR_SOURCE);
    let again =
        BenchDataset::prepare_chairs(&path, cache.path(), &cfg, &options, &|_, _| {}).unwrap();
    assert!(again.from_cache());
}
