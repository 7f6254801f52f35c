//! End-to-end: `cns-edit train` on a few real benches for a few steps, then `--resume`; the
//! loss log continues, the checkpoint advances and the exported model loads.

use cns_edit_engine::candle_core::Device;
use cns_edit_engine::model::ShapeModel;
use cns_edit_tests::shared_data;

fn train(
    data: &std::path::Path,
    out: &std::path::Path,
    cache: &std::path::Path,
    steps: u64,
    resume: bool,
) -> anyhow::Result<()> {
    train_category(data, Some("bench"), out, cache, steps, resume)
}

/// A tiny `cns-edit train` run; `category: None` leaves `--category` out.
fn train_category(
    data: &std::path::Path,
    category: Option<&str>,
    out: &std::path::Path,
    cache: &std::path::Path,
    steps: u64,
    resume: bool,
) -> anyhow::Result<()> {
    let steps = steps.to_string();
    let mut args = vec![
        "cns-edit".to_string(),
        "train".into(),
        "--data".into(),
        data.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--cache".into(),
        cache.display().to_string(),
        "--steps".into(),
        steps,
        "--batch".into(),
        "1".into(),
        "--width".into(),
        "8".into(),
        "--max-shapes".into(),
        "6".into(),
    ];
    if let Some(category) = category {
        args.extend(["--category".into(), category.into()]);
    }
    if resume {
        args.push("--resume".into());
    }
    cns_edit_app::cli::run_args(args)
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn train_then_resume() {
    let Some(data) = shared_data("train_then_resume") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("run");
    let cache = tmp.path().join("cache");
    train(&data, &out, &cache, 2, false).expect("first run");
    // A second run without --resume must refuse to clobber the first.
    let err = train(&data, &out, &cache, 3, false).expect_err("refuses");
    assert!(format!("{err:#}").contains("--resume"));
    train(&data, &out, &cache, 3, true).expect("resumed run");
    let csv = std::fs::read_to_string(out.join("losses.csv")).expect("loss log");
    let steps: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().expect("step").parse().expect("number"))
        .collect();
    assert_eq!(steps, vec![1, 2, 3]);
    let model = ShapeModel::load(&out.join("model"), &Device::Cpu).expect("exported model loads");
    assert_eq!(model.config.unet.model_channels, 8);
    assert_eq!(model.config.unet.in_channels, 8);
}

/// A second trainer on a folder a running one holds is refused before it touches anything
/// (it would interleave the loss log and overwrite the checkpoints); once the holder is
/// gone the folder is free again.
#[test]
fn a_second_trainer_on_a_running_folder_is_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("run");
    std::fs::create_dir_all(&out).expect("run folder");
    let missing_data = tmp.path().join("no-data");
    let cache = tmp.path().join("cache");
    let holder =
        std::fs::File::create(out.join(cns_edit_app::cli::train::RUN_LOCK)).expect("lock file");
    holder.lock().expect("the running trainer's lock");
    let err = train(&missing_data, &out, &cache, 2, false).expect_err("refused");
    let message = format!("{err:#}");
    assert!(message.contains("in use"), "{message}");
    assert!(message.contains(&out.display().to_string()), "{message}");
    let held: Vec<_> = std::fs::read_dir(&out)
        .expect("run folder")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert_eq!(
        held,
        vec![cns_edit_app::cli::train::RUN_LOCK],
        "the refused run wrote"
    );
    drop(holder);
    // Free again: the same command now gets as far as the (missing) data.
    let err = train(&missing_data, &out, &cache, 2, false).expect_err("no data");
    let message = format!("{err:#}");
    assert!(message.contains("has no bench data"), "{message}");
    // A resume names a run that is not there, and creates nothing.
    let elsewhere = tmp.path().join("never-ran");
    let err = train(&missing_data, &elsewhere, &cache, 2, true).expect_err("nothing to resume");
    assert!(format!("{err:#}").contains("no training run"), "{err:#}");
    assert!(!elsewhere.exists());
}

/// The tools around a trained model, end to end on a tiny run: `export-model` writes the
/// weights and a code prior (and refuses to replace a model folder without `--force`), and
/// `sample` draws meshes and a PNG grid from it.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn export_and_sample_a_tiny_run() {
    let Some(data) = shared_data("export_and_sample_a_tiny_run") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("run");
    let cache = tmp.path().join("cache");
    train(&data, &out, &cache, 2, false).expect("training run");
    assert!(
        out.join("model").join("prior.safetensors").is_file(),
        "train writes the code prior beside the model"
    );

    let exported = tmp.path().join("exported");
    let s = |p: &std::path::Path| p.display().to_string();
    let export = |force: bool| {
        let mut args = vec![
            "cns-edit".to_string(),
            "export-model".into(),
            "--run".into(),
            s(&out),
            "--out".into(),
            s(&exported),
            "--data".into(),
            s(&data),
            "--cache".into(),
            s(&cache),
            "--max-shapes".into(),
            "6".into(),
            "--weights".into(),
            "live".into(),
        ];
        if force {
            args.push("--force".into());
        }
        cns_edit_app::cli::run_args(args)
    };
    export(false).expect("export");
    assert!(export(false).is_err(), "refuses to replace a model folder");
    export(true).expect("export --force");
    let model = ShapeModel::load(&exported, &Device::Cpu).expect("exported model loads");
    assert!(
        model.config.coarse_norm.is_some(),
        "normalisation travels with the model"
    );

    // A model folder (e.g. from tools/gpu/train.py) re-stored as f16 with its own prior.
    let restored = tmp.path().join("restored");
    cns_edit_app::cli::run_args([
        "cns-edit",
        "export-model",
        "--from-model",
        &s(&exported),
        "--out",
        &s(&restored),
        "--data",
        &s(&data),
        "--cache",
        &s(&cache),
        "--max-shapes",
        "6",
    ])
    .expect("export --from-model");
    assert!(restored.join("prior.safetensors").is_file());
    ShapeModel::load(&restored, &Device::Cpu).expect("re-stored model loads");
    let err = cns_edit_app::cli::run_args([
        "cns-edit",
        "export-model",
        "--out",
        &s(&restored),
        "--data",
        &s(&data),
    ])
    .expect_err("needs --run or --from-model");
    assert!(format!("{err:#}").contains("--run"), "{err:#}");

    let samples = tmp.path().join("samples");
    cns_edit_app::cli::run_args([
        "cns-edit",
        "sample",
        "--model",
        &s(&exported),
        "--count",
        "2",
        "--steps",
        "2",
        "--out",
        &s(&samples),
    ])
    .expect("sample");
    let grid = image::open(samples.join("grid.png")).expect("grid PNG");
    assert_eq!((grid.width(), grid.height()), (2 * 256 + 2, 256));
    for i in 0..2 {
        let glb = samples.join(format!("sample_{i:03}.glb"));
        let bytes = std::fs::read(&glb).expect("sample mesh");
        assert_eq!(&bytes[..4], b"glTF", "{} is a GLB", glb.display());
    }
}

/// Chairs (ModelNet10 occupancy) train through the same command and make a model of their
/// own category; a resumed chair run trains on chairs without being told (it once took the
/// default, benches), and refuses another category.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn train_a_chair_model() {
    let Some(data) = shared_data("train_a_chair_model") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("chair-run");
    let cache = tmp.path().join("cache");
    train_category(&data, Some("chair"), &out, &cache, 1, false).expect("chairs");
    let model = ShapeModel::load(&out.join("model"), &Device::Cpu).expect("chair model loads");
    assert_eq!(model.config.category, "chair");
    // The dataset cache holds one prepared set per category and representation: a resume that
    // loaded benches would add one.
    let cached = || {
        let mut names: Vec<_> = std::fs::read_dir(&cache)
            .expect("dataset cache")
            .map(|e| e.expect("cache entry").file_name())
            .collect();
        names.sort();
        names
    };
    let before = cached();
    train_category(&data, None, &out, &cache, 2, true).expect("resumed without --category");
    assert_eq!(cached(), before, "the resumed run loaded another dataset");
    let err = train_category(&data, Some("bench"), &out, &cache, 3, true)
        .expect_err("a resume on another category");
    assert!(
        format!("{err:#}").contains("trains on chair shapes"),
        "{err:#}"
    );
    let err = train_category(
        &data,
        Some("table"),
        &tmp.path().join("t"),
        &tmp.path().join("c"),
        1,
        false,
    )
    .expect_err("unknown category");
    assert!(format!("{err:#}").contains("table"), "{err:#}");
}

/// The shipped bench model's folder.
fn shipped_bench() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/bench")
}

/// `cns-edit train` for 2 steps of batch 2 on the first 6 shapes of `data` into `out`, caching
/// under `tmp`, with `args` and then `extra`.
fn short_run(
    data: &std::path::Path,
    tmp: &std::path::Path,
    out: &std::path::Path,
    args: &[&str],
    extra: &[&str],
) -> anyhow::Result<()> {
    let s = |p: &std::path::Path| p.display().to_string();
    let all: Vec<String> = [
        "cns-edit",
        "train",
        "--data",
        &s(data),
        "--out",
        &s(out),
        "--cache",
        &s(&tmp.join("cache")),
        "--steps",
        "2",
        "--batch",
        "2",
        "--max-shapes",
        "6",
    ]
    .iter()
    .chain(args)
    .chain(extra)
    .map(|a| a.to_string())
    .collect();
    cns_edit_app::cli::run_args(all)
}

/// The names of the tensors whose values differ between the model folders `from` and `to`
/// (asserting that `to` has every tensor of `from`, and no other).
fn changed_tensors(from: &std::path::Path, to: &std::path::Path) -> Vec<String> {
    let (before, after) = (weight_values(from), weight_values(to));
    assert_eq!(before.len(), after.len(), "every tensor is exported");
    let mut changed: Vec<String> = before
        .iter()
        .filter(|(name, v)| after.get(*name) != Some(*v))
        .map(|(name, _)| name.clone())
        .collect();
    changed.sort();
    changed
}

/// Asserts that the tensors `changed` (see [`changed_tensors`]) of `what` are all, and
/// include some, of the networks named by `prefix`.
fn assert_trained_only(changed: &[String], prefix: &str, what: &str) {
    assert!(
        changed.iter().all(|n| n.starts_with(prefix)),
        "changed in {what}: {changed:?}"
    );
    assert!(
        changed.iter().any(|n| n.starts_with(prefix)),
        "{prefix}* did not train in {what}"
    );
}

/// Every tensor of a model folder's weights, as f32 values by name.
fn weight_values(dir: &std::path::Path) -> std::collections::HashMap<String, Vec<f32>> {
    cns_edit_engine::candle_core::safetensors::load(dir.join("model.safetensors"), &Device::Cpu)
        .expect("weights")
        .into_iter()
        .map(|(name, t)| {
            let v = t
                .to_dtype(cns_edit_engine::candle_core::DType::F32)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1::<f32>())
                .expect("values");
            (name, v)
        })
        .collect()
}

/// The last row of a run's loss log, split into its columns.
fn last_loss_row(out: &std::path::Path) -> Vec<String> {
    let csv = std::fs::read_to_string(out.join("losses.csv")).expect("loss log");
    let last = csv.lines().last().expect("a row");
    last.split(',').map(str::to_owned).collect()
}

/// `--init-model` + `--only detail`: a run that starts from the shipped model and trains its
/// detail decoder alone; the exported model keeps the encoder and U-Net bit for bit (f16, as
/// shipped) and changes the decoder. `--only detail` without a model to start from is refused.
/// `--detail-blocks N + 2` grows the shipped decoder (N blocks) by two blocks.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn fine_tune_the_detail_decoder_of_the_shipped_model() {
    let Some(data) = shared_data("fine_tune_the_detail_decoder_of_the_shipped_model") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let shipped = shipped_bench();
    let out = tmp.path().join("detail-run");
    let run = |extra: &[&str]| short_run(&data, tmp.path(), &out, &["--only", "detail"], extra);
    let err = run(&[]).expect_err("--only detail needs a model");
    assert!(format!("{err:#}").contains("--init-model"), "{err:#}");
    run(&[
        "--init-model",
        &shipped.display().to_string(),
        "--lr",
        "1e-3",
        "--warmup",
        "1",
    ])
    .expect("detail run");
    let changed = changed_tensors(&shipped, &out.join("model"));
    assert_trained_only(&changed, "detail.", "a detail-only run");
    // The frozen networks keep the statistics they were trained with.
    let config = |dir: &std::path::Path| {
        cns_edit_engine::model::weights::load_config(dir).expect("model config")
    };
    assert_eq!(
        config(&out.join("model")).coarse_norm,
        config(&shipped).coarse_norm
    );
    let cols = last_loss_row(&out);
    assert_eq!(cols[1], "0", "no diffusion loss: {cols:?}");
    assert!(
        cols[2].parse::<f32>().expect("detail loss") > 0.0,
        "{cols:?}"
    );
    // `--detail-blocks` above the model's grows its decoder: every tensor of the model is
    // there (the encoder and U-Net bit for bit, the decoder's near its trained values after two
    // small steps, where a fresh decoder's would be unrelated), and the added blocks are new.
    let n = config(&shipped).detail.num_res_blocks;
    let grown = tmp.path().join("grown-run");
    short_run(
        &data,
        tmp.path(),
        &grown,
        &["--only", "detail"],
        &[
            "--init-model",
            &shipped.display().to_string(),
            "--detail-blocks",
            &(n + 2).to_string(),
            "--lr",
            "1e-5",
            "--warmup",
            "1",
        ],
    )
    .expect("grown detail run");
    let (before, after) = (weight_values(&shipped), weight_values(&grown.join("model")));
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    for (name, v) in &before {
        let now = after.get(name).unwrap_or_else(|| panic!("{name} dropped"));
        if name.starts_with("detail.") {
            let moved: Vec<f32> = now.iter().zip(v).map(|(a, b)| a - b).collect();
            assert!(
                norm(&moved) <= 0.05 * norm(v).max(1e-3),
                "{name} moved {} from {}",
                norm(&moved),
                norm(v)
            );
        } else {
            assert_eq!(now, v, "{name} changed");
        }
    }
    let mut added: Vec<&String> = after.keys().filter(|k| !before.contains_key(*k)).collect();
    added.sort();
    assert!(!added.is_empty());
    let new_blocks = [
        format!("detail.blocks.{n}."),
        format!("detail.blocks.{}.", n + 1),
    ];
    assert!(
        added
            .iter()
            .all(|k| new_blocks.iter().any(|p| k.starts_with(p.as_str()))),
        "{added:?}"
    );
    assert_eq!(config(&grown.join("model")).detail.num_res_blocks, n + 2);
}

/// `--init-model` + `--only diffusion --prediction v --timesteps uniform`: an eps-model
/// fine-tuned to v; the export says v, keeps the detail decoder bit for bit and the model's
/// coarse statistics, and changes the U-Net. `--only diffusion` without a model is refused.
/// The eps-model is a copy of the shipped chair model whose config declares eps-prediction
/// (the shipped models are, or may become, v-models; the networks are the same either way, and
/// the run reads the objective from the config).
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn fine_tune_an_eps_model_to_v_prediction() {
    let Some(data) = shared_data("fine_tune_an_eps_model_to_v_prediction") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let shipped = tmp.path().join("eps-model");
    copy_as_eps_model(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/chair"),
        &shipped,
    );
    let out = tmp.path().join("v-run");
    let args = [
        "--category",
        "chair",
        "--only",
        "diffusion",
        "--prediction",
        "v",
        "--timesteps",
        "uniform",
    ];
    let run = |extra: &[&str]| short_run(&data, tmp.path(), &out, &args, extra);
    let err = run(&[]).expect_err("--only diffusion needs a model");
    assert!(format!("{err:#}").contains("--init-model"), "{err:#}");
    run(&[
        "--init-model",
        &shipped.display().to_string(),
        "--warmup",
        "1",
    ])
    .expect("v run");
    let changed = changed_tensors(&shipped, &out.join("model"));
    assert!(
        !changed.iter().any(|n| n.starts_with("detail.")),
        "changed in a diffusion-only run: {changed:?}"
    );
    assert!(
        changed.iter().any(|n| n.starts_with("unet.")),
        "the U-Net did not train"
    );
    let config = |dir: &std::path::Path| {
        cns_edit_engine::model::weights::load_config(dir).expect("model config")
    };
    let (exported, original) = (config(&out.join("model")), config(&shipped));
    assert_eq!(
        exported.schedule.prediction,
        cns_edit_engine::diffusion::Prediction::V
    );
    assert_eq!(
        original.schedule.prediction,
        cns_edit_engine::diffusion::Prediction::Epsilon
    );
    assert_eq!(exported.coarse_norm, original.coarse_norm);
    let cols = last_loss_row(&out);
    assert!(cols[1].parse::<f32>().expect("v loss") > 0.0, "{cols:?}");
    assert_eq!(cols[2], "0", "no detail loss: {cols:?}");
}

/// `--only unet` from the shipped chair model, `--category` left out: the run trains on
/// chairs (the initial model's category), changes the U-Net alone and keeps the encoder and
/// the detail decoder bit for bit. Without `--init-model` it is refused.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn train_the_unet_alone_on_the_kept_encoders_codes() {
    let Some(data) = shared_data("train_the_unet_alone_on_the_kept_encoders_codes") else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/chair");
    let out = tmp.path().join("unet-run");
    let run = |extra: &[&str]| short_run(&data, tmp.path(), &out, &["--only", "unet"], extra);
    let err = run(&[]).expect_err("--only unet needs a model");
    assert!(format!("{err:#}").contains("--init-model"), "{err:#}");
    run(&["--init-model", &shipped.display().to_string()]).expect("U-Net-only run");
    let changed = changed_tensors(&shipped, &out.join("model"));
    assert_trained_only(&changed, "unet.", "a U-Net-only run");
    let config = cns_edit_engine::model::weights::load_config(&out.join("model")).expect("config");
    assert_eq!(config.category, "chair", "the initial model's category");
}

/// Copies the model folder `from` (its config and weights) to `to`, with the config's
/// `schedule.prediction` set to eps.
fn copy_as_eps_model(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).expect("model copy folder");
    for name in ["model.safetensors", "prior.safetensors"] {
        std::fs::copy(from.join(name), to.join(name)).expect(name);
    }
    let text = std::fs::read_to_string(from.join("config.json")).expect("config.json");
    let mut config: serde_json::Value = serde_json::from_str(&text).expect("config.json parses");
    config["schedule"]["prediction"] = serde_json::Value::from("epsilon");
    std::fs::write(
        to.join("config.json"),
        serde_json::to_string_pretty(&config).expect("config serialises"),
    )
    .expect("write config.json");
}

/// `--only sketch` from the shipped bench model: the exported model keeps every shipped tensor
/// bit for bit and adds the sketch (its config says so); the sampler then starts from the
/// sketch by default, `--start-t` and `--from-noise` choose the start, and a `--start-t` the
/// shipped model (no sketch) cannot use is refused. Without `--init-model` the run is refused.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn train_a_sketch_beside_the_shipped_model_and_sample_from_it() {
    let Some(data) = shared_data("train_a_sketch_beside_the_shipped_model_and_sample_from_it")
    else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let shipped = shipped_bench();
    let out = tmp.path().join("sketch-run");
    let run = |extra: &[&str]| short_run(&data, tmp.path(), &out, &["--only", "sketch"], extra);
    let err = run(&[]).expect_err("--only sketch needs a model");
    assert!(format!("{err:#}").contains("--init-model"), "{err:#}");
    run(&["--init-model", &shipped.display().to_string()]).expect("sketch-only run");
    let model_dir = out.join("model");
    let (before, after) = (weight_values(&shipped), weight_values(&model_dir));
    for (name, values) in &before {
        assert_eq!(after.get(name), Some(values), "{name} changed");
    }
    let added: Vec<&String> = after.keys().filter(|k| !before.contains_key(*k)).collect();
    assert!(
        !added.is_empty() && added.iter().all(|k| k.starts_with("sketch.")),
        "{added:?}"
    );
    let config = cns_edit_engine::model::weights::load_config(&model_dir).expect("config");
    let sketch = config.sketch.expect("the config has the sketch");
    let cols = last_loss_row(&out);
    assert!(
        cols[1].parse::<f32>().expect("sketch loss") > 0.0,
        "{cols:?}"
    );

    use cns_edit_app::cli::sample::{ChainStartArgs, SamplerArgs, sample_volumes};
    let sample = |model: &std::path::Path, start_t: Option<usize>, from_noise: bool| {
        let model = ShapeModel::load(model, &Device::Cpu).expect("model loads");
        let prior = cns_edit_engine::model::prior::LatentPrior::load(&model_dir).expect("prior");
        let sampler = SamplerArgs {
            seed: 0,
            steps: 2,
            eta: Some(0.0),
            guidance: Some(1.0),
            temperature: 1.0,
            start: ChainStartArgs {
                start_t,
                from_noise,
            },
        };
        sample_volumes(&model, &prior, 1, &sampler, |_| ()).map(|volumes| volumes[0].data.clone())
    };
    let by_default = sample(&model_dir, None, false).expect("sample");
    let at_start = sample(&model_dir, Some(sketch.start_t), false).expect("sample");
    assert_eq!(by_default, at_start, "the default start");
    let noise = sample(&model_dir, None, true).expect("sample");
    assert_ne!(by_default, noise, "from pure noise");
    let err = sample(&model_dir, Some(1000), false).expect_err("past the schedule");
    assert!(format!("{err:#}").contains("1000"), "{err:#}");
    let err = sample(&shipped, Some(300), false).expect_err("no sketch");
    assert!(format!("{err:#}").contains("no sketch"), "{err:#}");
}
