use super::*;

fn tiny_model() -> ModelConfig {
    ModelConfig::tiny(2, 4)
}

/// A few fixed smooth volumes.
struct Toy {
    items: Vec<Tensor>,
}

impl Toy {
    fn new() -> Self {
        let dev = Device::Cpu;
        let items = (0..4)
            .map(|s| {
                let data: Vec<f32> = (0..2 * 8 * 8 * 8)
                    .map(|i| ((i as f32) * 0.05 * (s + 1) as f32).sin())
                    .collect();
                Tensor::from_vec(data, (2, 8, 8, 8), &dev).expect("toy tensor")
            })
            .collect();
        Self { items }
    }
}

impl TrainingSet for Toy {
    fn len(&self) -> usize {
        self.items.len()
    }

    fn batch(&self, indices: &[usize], device: &Device) -> Result<TrainBatch> {
        let xs: Vec<&Tensor> = indices.iter().map(|&i| &self.items[i]).collect();
        let coarse = Tensor::stack(&xs, 0)
            .map_err(cerr)?
            .to_device(device)
            .map_err(cerr)?;
        let input = coarse.narrow(1, 0, 1).map_err(cerr)?;
        let target = Tensor::cat(&[&input; 7], 1).map_err(cerr)?;
        Ok(TrainBatch {
            coarse,
            detail: Some((input, target)),
        })
    }
}

fn train_config() -> TrainConfig {
    TrainConfig {
        batch_size: 2,
        warmup_steps: 1,
        adamw: AdamWConfig {
            lr: 1e-3,
            ..AdamWConfig::default()
        },
        seed: 42,
        ..TrainConfig::default()
    }
}

fn params_of(t: &Trainer) -> Vec<Vec<f32>> {
    t.opt
        .params()
        .iter()
        .map(|(_, p)| {
            p.as_tensor()
                .flatten_all()
                .expect("flat")
                .to_vec1()
                .expect("vec")
        })
        .collect()
}

/// Trains 60 steps, checking each step's stats with `check`, and asserts that the detail
/// loss of the last 10 steps averages under half that of the first 10.
fn assert_detail_loss_halves(t: &mut Trainer, data: &Toy, check: impl Fn(&StepStats)) {
    let mut first = Vec::new();
    let mut last = Vec::new();
    for i in 0..60 {
        let s = t.train_step(data).expect("step");
        check(&s);
        if i < 10 {
            first.push(s.loss_detail);
        }
        if i >= 50 {
            last.push(s.loss_detail);
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        mean(&last) < 0.5 * mean(&first),
        "{} -> {}",
        mean(&first),
        mean(&last)
    );
}

#[test]
fn resume_continues_exactly() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let mut straight = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    for _ in 0..4 {
        straight.train_step(&data).expect("step");
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let mut first = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    for _ in 0..2 {
        first.train_step(&data).expect("step");
    }
    first.save_checkpoint(dir.path(), 1.0).expect("checkpoint");
    drop(first);
    let mut resumed = Trainer::resume(dir.path(), &dev).expect("resume");
    assert_eq!(resumed.step(), 2);
    for _ in 0..2 {
        resumed.train_step(&data).expect("step");
    }
    let (a, b) = (params_of(&straight), params_of(&resumed));
    let worst = a
        .iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "resumed run differs by {worst}");
    // The same seed gives the same initial weights; another seed does not.
    let other = Trainer::new(
        tiny_model(),
        TrainConfig {
            seed: 7,
            ..train_config()
        },
        &dev,
    )
    .expect("trainer");
    let again = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    assert_eq!(
        params_of(&again),
        params_of(&Trainer::new(tiny_model(), train_config(), &dev).expect("t"))
    );
    assert_ne!(params_of(&other), params_of(&again));
}

#[test]
fn loss_falls_and_export_loads() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let mut trainer = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    assert_detail_loss_halves(&mut trainer, &data, |s| {
        assert!(s.loss_eps.is_finite() && s.loss_detail.is_finite());
    });
    let dir = tempfile::tempdir().expect("tempdir");
    trainer
        .export(dir.path(), DType::F16, false)
        .expect("export");
    let model = ShapeModel::load(dir.path(), &dev).expect("exported model loads");
    assert_eq!(model.config, tiny_model());
}

#[test]
fn detail_batch_trains_the_detail_decoder_on_part_of_the_batch() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let mut full = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    let part_cfg = TrainConfig {
        detail_batch: Some(1),
        ..train_config()
    };
    let mut part = Trainer::new(tiny_model(), part_cfg, &dev).expect("trainer");
    let a = full.train_step(&data).expect("step");
    let b = part.train_step(&data).expect("step");
    // Same batch, timesteps and noise: the diffusion loss agrees, the detail loss is taken
    // over another set of shapes.
    assert_eq!(a.loss_eps, b.loss_eps);
    assert!(b.loss_detail.is_finite() && b.loss_detail > 0.0);
    assert_ne!(a.loss_detail, b.loss_detail);
    // Checkpoints from before the setting existed still load: it defaults to the whole batch.
    let mut json = serde_json::to_value(train_config()).expect("json");
    json.as_object_mut().expect("object").remove("detail_batch");
    let old: TrainConfig = serde_json::from_value(json).expect("old config");
    assert_eq!(old.detail_batch, None);
}

#[test]
fn reset_ema_restarts_the_average_at_the_weights() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let mut t = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    t.train_step(&data).expect("step");
    t.reset_ema().expect("reset");
    let dir = tempfile::tempdir().expect("tempdir");
    t.export_weights(dir.path(), DType::F32, true, WeightSource::Ema)
        .expect("ema export");
    let ema = ShapeModel::load(dir.path(), &dev).expect("load");
    t.export_weights(dir.path(), DType::F32, true, WeightSource::Live)
        .expect("live export");
    let live = ShapeModel::load(dir.path(), &dev).expect("load");
    let w = |m: &ShapeModel| {
        m.encoder
            .forward(&data.items[0].unsqueeze(0).expect("batch"))
            .expect("encode")
            .flatten_all()
            .expect("flat")
            .to_vec1::<f32>()
            .expect("vec")
    };
    assert_eq!(w(&ema), w(&live));
}

/// Every tensor of a model folder's weights, flattened, by name.
fn folder_tensors(dir: &Path) -> HashMap<String, Vec<f32>> {
    candle_core::safetensors::load(dir.join(weights::WEIGHTS_FILE), &Device::Cpu)
        .expect("weights load")
        .into_iter()
        .map(|(k, v)| {
            let v = v
                .to_dtype(DType::F32)
                .and_then(|v| v.flatten_all())
                .and_then(|v| v.to_vec1::<f32>())
                .expect("values");
            (k, v)
        })
        .collect()
}

/// A "trained" model folder: a few joint steps on `data`, exported (live weights, f32), with
/// its tensors.
fn trained_folder(data: &Toy, dev: &Device) -> (tempfile::TempDir, HashMap<String, Vec<f32>>) {
    trained_folder_of(tiny_model(), data, dev)
}

/// [`trained_folder`] of the model `model`.
fn trained_folder_of(
    model: ModelConfig,
    data: &Toy,
    dev: &Device,
) -> (tempfile::TempDir, HashMap<String, Vec<f32>>) {
    let mut base = Trainer::new(model, train_config(), dev).expect("trainer");
    for _ in 0..3 {
        base.train_step(data).expect("step");
    }
    let base_dir = tempfile::tempdir().expect("tempdir");
    base.export_weights(base_dir.path(), DType::F32, true, WeightSource::Live)
        .expect("export");
    let before = folder_tensors(base_dir.path());
    (base_dir, before)
}

#[test]
fn detail_only_run_from_a_model_folder_trains_the_decoder_and_keeps_the_rest() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let (base_dir, before) = trained_folder(&data, &dev);

    let cfg = TrainConfig {
        networks: TrainNetworks::Detail,
        ..train_config()
    };
    let mut t = Trainer::from_model(base_dir.path(), cfg.clone(), &dev).expect("from model");
    assert_eq!(t.step(), 0);
    assert!(t.opt.params().iter().all(|(k, _)| k.starts_with("detail.")));
    // Loaded exactly: exporting before any step gives the folder's weights back.
    let loaded_dir = tempfile::tempdir().expect("tempdir");
    t.export(loaded_dir.path(), DType::F32, true)
        .expect("export");
    assert_eq!(folder_tensors(loaded_dir.path()), before);

    assert_detail_loss_halves(&mut t, &data, |s| {
        assert_eq!(s.loss_eps, 0.0, "no diffusion loss in a detail-only step");
    });
    // The export has every tensor: the encoder and U-Net as loaded, the decoder changed.
    let out = tempfile::tempdir().expect("tempdir");
    t.export(out.path(), DType::F32, true).expect("export");
    let after = folder_tensors(out.path());
    assert_eq!(after.len(), before.len());
    let mut changed = 0;
    for (k, v) in &after {
        if k.starts_with("detail.") {
            changed += usize::from(v != &before[k]);
        } else {
            assert_eq!(v, &before[k], "{k} changed in a detail-only run");
        }
    }
    assert!(changed > 0, "the detail decoder did not change");

    // A detail-only checkpoint resumes exactly, frozen weights included.
    let ck = tempfile::tempdir().expect("tempdir");
    t.save_checkpoint(ck.path(), 1.0).expect("checkpoint");
    let mut resumed = Trainer::resume(ck.path(), &dev).expect("resume");
    assert_eq!(resumed.config.networks, TrainNetworks::Detail);
    let a = t.train_step(&data).expect("step");
    let b = resumed.train_step(&data).expect("step");
    assert_eq!(a.loss_detail, b.loss_detail);
    let re = tempfile::tempdir().expect("tempdir");
    resumed.export(re.path(), DType::F32, true).expect("export");
    for (k, v) in folder_tensors(re.path()) {
        if !k.starts_with("detail.") {
            assert_eq!(v, before[&k], "{k} lost on resume");
        }
    }
}

#[test]
fn from_model_names_a_missing_or_misshaped_tensor() {
    let dev = Device::Cpu;
    let base = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    let dir = tempfile::tempdir().expect("tempdir");
    base.export(dir.path(), DType::F32, true).expect("export");
    let path = dir.path().join(weights::WEIGHTS_FILE);
    let mut tensors = candle_core::safetensors::load(&path, &dev).expect("load");
    let name = "detail.conv_out.weight";
    let good = tensors
        .remove(name)
        .expect("the tiny model has a detail conv_out");
    candle_core::safetensors::save(&tensors, &path).expect("save");
    let err = Trainer::from_model(dir.path(), train_config(), &dev)
        .err()
        .expect("a missing tensor is an error")
        .to_string();
    assert!(err.contains(name), "{err}");
    let wrong = Tensor::zeros((1, 1, 1), DType::F32, &dev).expect("zeros");
    tensors.insert(name.to_string(), wrong);
    drop(good);
    candle_core::safetensors::save(&tensors, &path).expect("save");
    let err = Trainer::from_model(dir.path(), train_config(), &dev)
        .err()
        .expect("a mis-shaped tensor is an error")
        .to_string();
    assert!(err.contains(name) && err.contains("shape"), "{err}");
}

#[test]
fn a_wider_detail_decoder_starts_fresh_beside_the_loaded_networks() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let base = Trainer::new(tiny_model(), train_config(), &dev).expect("trainer");
    let base_dir = tempfile::tempdir().expect("tempdir");
    base.export(base_dir.path(), DType::F32, true)
        .expect("export");
    let before = folder_tensors(base_dir.path());
    let narrow = base.model_config.detail.clone();
    let wider = DetailConfig {
        model_channels: narrow.model_channels * 2,
        num_res_blocks: narrow.num_res_blocks + 1,
        ..narrow.clone()
    };
    let cfg = TrainConfig {
        networks: TrainNetworks::Detail,
        ..train_config()
    };
    let mut t = Trainer::from_model_with_detail(base_dir.path(), wider.clone(), cfg, &dev)
        .expect("from model with a wider decoder");
    assert_eq!(t.model_config.detail, wider);
    let out = tempfile::tempdir().expect("tempdir");
    t.export(out.path(), DType::F32, true).expect("export");
    let fresh = folder_tensors(out.path());
    // The encoder and U-Net are the folder's; the decoder has the new architecture's tensors
    // (a block more, twice the width): all but the output bias (7 values either way) differ
    // from the old ones in size.
    for (k, v) in &fresh {
        if k.starts_with("detail.") {
            if let Some(old) = before.get(k).filter(|_| k != "detail.conv_out.bias") {
                assert_ne!(v.len(), old.len(), "{k} kept the old decoder's shape");
            }
        } else {
            assert_eq!(v, &before[k], "{k} not loaded");
        }
    }
    let blocks = |m: &HashMap<String, Vec<f32>>, i: usize| {
        m.keys()
            .any(|k| k.starts_with(&format!("detail.blocks.{i}.")))
    };
    assert!(blocks(&fresh, narrow.num_res_blocks) && !blocks(&before, narrow.num_res_blocks));
    assert_detail_loss_halves(&mut t, &data, |s| assert_eq!(s.loss_eps, 0.0));
    let reloaded = weights::load_config(out.path()).expect("config");
    assert_eq!(
        reloaded.detail, wider,
        "the export's config names the new decoder"
    );
}

#[test]
fn a_deeper_detail_decoder_grows_from_the_models() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let (base_dir, before) = trained_folder(&data, &dev);
    let base = weights::load_config(base_dir.path())
        .expect("config")
        .detail;
    let deeper = DetailConfig {
        num_res_blocks: base.num_res_blocks + 2,
        ..base.clone()
    };
    assert!(deeper.grows(&base) && !base.grows(&base) && !base.grows(&deeper));
    let wider = DetailConfig {
        model_channels: base.model_channels * 2,
        ..deeper.clone()
    };
    assert!(!wider.grows(&base), "another width starts fresh");
    let cfg = TrainConfig {
        networks: TrainNetworks::Detail,
        ..train_config()
    };
    let mut grown =
        Trainer::from_model_with_detail(base_dir.path(), deeper.clone(), cfg.clone(), &dev)
            .expect("grown");
    let out = tempfile::tempdir().expect("tempdir");
    grown.export(out.path(), DType::F32, true).expect("export");
    let after = folder_tensors(out.path());
    // Every tensor of the model is kept; the decoder has two blocks more.
    for (k, v) in &before {
        assert_eq!(v, &after[k], "{k} not kept");
    }
    let added: Vec<_> = after.keys().filter(|k| !before.contains_key(*k)).collect();
    assert!(!added.is_empty());
    for k in &added {
        assert!(
            k.starts_with(&format!("detail.blocks.{}.", base.num_res_blocks))
                || k.starts_with(&format!("detail.blocks.{}.", base.num_res_blocks + 1)),
            "{k}"
        );
    }
    // The grown decoder starts with the model's output exactly.
    let decoder = |dir: &Path, cfg: &DetailConfig| {
        let tensors =
            candle_core::safetensors::load(dir.join(weights::WEIGHTS_FILE), &dev).expect("load");
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
        crate::model::DetailDecoder::new(vb.pp("detail"), cfg).expect("decoder")
    };
    let x = Tensor::randn(0f32, 1.0, (2, base.in_channels, 6, 6, 6), &dev).expect("x");
    let values = |d: crate::model::DetailDecoder| {
        d.forward(&x)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .expect("forward")
    };
    assert_eq!(
        values(decoder(out.path(), &deeper)),
        values(decoder(base_dir.path(), &base))
    );
    // So does its loss on the same batch (the grown trainer's initialisation drew more random
    // numbers, so its draws are set to the plain one's), and then it trains.
    let mut plain = Trainer::from_model(base_dir.path(), cfg, &dev).expect("from model");
    grown.rng = plain.rng.clone();
    let a = plain.train_step(&data).expect("step");
    let b = grown.train_step(&data).expect("step");
    assert_eq!(a.loss_detail, b.loss_detail);
    assert_detail_loss_halves(&mut grown, &data, |s| assert_eq!(s.loss_eps, 0.0));
    assert_eq!(grown.model_config.detail, deeper);
}

#[test]
fn the_surface_loss_trains_the_detail_decoder() {
    let data = Toy::new();
    let dev = Device::Cpu;
    // The toy's detail volumes are 8^3: a 16^3 representation.
    let mut model = tiny_model();
    model.representation.resolution = 16;
    model.fine_norm = vec![crate::data::representation::Normalization::identity(7)];
    let cfg = |detail_loss| TrainConfig {
        networks: TrainNetworks::Detail,
        detail_loss,
        ..train_config()
    };
    let mut bands = Trainer::new(model.clone(), cfg(DetailLoss::Bands), &dev).expect("trainer");
    let mut surface = Trainer::new(model.clone(), cfg(DetailLoss::Surface), &dev).expect("trainer");
    // Same weights and batch, another loss.
    let a = bands.train_step(&data).expect("step");
    let b = surface.train_step(&data).expect("step");
    assert!(b.loss_detail.is_finite() && b.loss_detail > 0.0);
    assert_ne!(a.loss_detail, b.loss_detail);
    let mut fresh = Trainer::new(model, cfg(DetailLoss::Surface), &dev).expect("trainer");
    assert_detail_loss_halves(&mut fresh, &data, |s| assert_eq!(s.loss_eps, 0.0));
    // Checkpoints from before the setting existed still load, with the bands' loss.
    let mut json = serde_json::to_value(train_config()).expect("json");
    json.as_object_mut().expect("object").remove("detail_loss");
    let old: TrainConfig = serde_json::from_value(json).expect("old config");
    assert_eq!(old.detail_loss, DetailLoss::Bands);
}

/// Takes 59 more steps of `t` after one whose diffusion loss was `first`, and asserts that the
/// mean loss of the last 10 of the 60 is below 0.9 of the first 10's.
fn assert_diffusion_loss_falls(t: &mut Trainer, data: &Toy, first: f32) {
    let mut losses = vec![first];
    for _ in 0..59 {
        losses.push(t.train_step(data).expect("step").loss_eps);
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        mean(&losses[50..]) < 0.9 * mean(&losses[..10]),
        "{} -> {}",
        mean(&losses[..10]),
        mean(&losses[50..])
    );
}

#[test]
fn an_eps_model_moves_to_v_with_its_detail_decoder_kept() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let (base_dir, before) = trained_folder(&data, &dev);

    let cfg = TrainConfig {
        networks: TrainNetworks::Diffusion,
        timesteps: TimestepSampling::Uniform,
        ..train_config()
    };
    let mut t = Trainer::from_model(base_dir.path(), cfg, &dev).expect("from model");
    assert!(
        t.opt
            .params()
            .iter()
            .all(|(k, _)| !k.starts_with("detail."))
    );
    t.set_prediction(Prediction::V)
        .expect("before the first step");
    // A run that keeps the U-Net cannot relabel what it predicts.
    let detail_only = TrainConfig {
        networks: TrainNetworks::Detail,
        ..train_config()
    };
    let mut keeps = Trainer::from_model(base_dir.path(), detail_only, &dev).expect("from model");
    assert!(keeps.set_prediction(Prediction::V).is_err());
    assert!(
        keeps.set_prediction(Prediction::Epsilon).is_ok(),
        "unchanged is fine"
    );
    // The loss is the v-MSE: at step 0 the output is the eps-model's, whose error against v
    // differs from its error against the noise.
    let mut eps_twin = Trainer::from_model(
        base_dir.path(),
        TrainConfig {
            networks: TrainNetworks::Diffusion,
            timesteps: TimestepSampling::Uniform,
            ..train_config()
        },
        &dev,
    )
    .expect("from model");
    let first_v = t.train_step(&data).expect("step");
    let first_eps = eps_twin.train_step(&data).expect("step");
    assert_ne!(first_v.loss_eps, first_eps.loss_eps);
    assert_eq!(
        first_v.loss_detail, 0.0,
        "the detail decoder is not trained"
    );
    assert!(
        t.set_prediction(Prediction::Epsilon).is_err(),
        "the objective changed midway"
    );
    assert_diffusion_loss_falls(&mut t, &data, first_v.loss_eps);
    // The export says v, keeps the decoder bit for bit, and loads as a v-model.
    let out = tempfile::tempdir().expect("tempdir");
    t.export(out.path(), DType::F32, true).expect("export");
    for (k, v) in folder_tensors(out.path()) {
        if k.starts_with("detail.") {
            assert_eq!(v, before[&k], "{k} changed");
        }
    }
    let model = ShapeModel::load(out.path(), &dev).expect("loads");
    assert_eq!(model.config.schedule.prediction, Prediction::V);
    // A checkpoint resumes as the v-run it was.
    let ck = tempfile::tempdir().expect("tempdir");
    t.save_checkpoint(ck.path(), 1.0).expect("checkpoint");
    let mut resumed = Trainer::resume(ck.path(), &dev).expect("resume");
    assert_eq!(resumed.model_config.schedule.prediction, Prediction::V);
    let a = t.train_step(&data).expect("step");
    let b = resumed.train_step(&data).expect("step");
    assert_eq!(a.loss_eps, b.loss_eps);
}

#[test]
fn a_unet_only_run_trains_on_its_kept_encoders_codes() {
    let data = Toy::new();
    let dev = Device::Cpu;
    let (base_dir, before) = trained_folder(&data, &dev);
    let cfg = |networks| TrainConfig {
        networks,
        batch_size: 3,
        timesteps: TimestepSampling::Uniform,
        ..train_config()
    };
    let mut unet =
        Trainer::from_model(base_dir.path(), cfg(TrainNetworks::Unet), &dev).expect("from model");
    assert!(
        unet.opt
            .params()
            .iter()
            .all(|(k, _)| k.starts_with("unet."))
    );
    let mut both = Trainer::from_model(base_dir.path(), cfg(TrainNetworks::Diffusion), &dev)
        .expect("from model");
    // Same weights, batch, timesteps and noise: the first step's loss is the same, the cached
    // code being the encoder's own.
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-5 * b.abs().max(1.0);
    let (a, b) = (
        unet.train_step(&data).expect("step"),
        both.train_step(&data).expect("step"),
    );
    assert!(close(a.loss_eps, b.loss_eps), "{a:?} vs {b:?}");
    assert_eq!(a.loss_detail, 0.0, "the detail decoder is not trained");
    assert_diffusion_loss_falls(&mut unet, &data, a.loss_eps);
    // Every shape was drawn and encoded once; the cache holds the kept encoder's codes.
    assert_eq!(unet.codes.1.len(), data.len());
    for (&i, code) in &unet.codes.1 {
        let fresh = unet
            .model
            .encoder
            .forward(&data.items[i].unsqueeze(0).expect("batch of one"))
            .and_then(|z| z.squeeze(0))
            .and_then(|z| (z - code)?.abs()?.max_all()?.to_scalar::<f32>())
            .expect("fresh code");
        assert_eq!(fresh, 0.0, "shape {i}: cached code off by {fresh}");
    }
    // The export keeps the encoder and the decoder bit for bit and changes the U-Net.
    let out = tempfile::tempdir().expect("tempdir");
    unet.export(out.path(), DType::F32, true).expect("export");
    let mut unet_changed = false;
    for (k, v) in folder_tensors(out.path()) {
        if k.starts_with("unet.") {
            unet_changed |= v != before[&k];
        } else {
            assert_eq!(v, before[&k], "{k} changed");
        }
    }
    assert!(unet_changed, "the U-Net did not train");
    // A checkpoint resumes exactly as a U-Net-only run, its cache built again from the kept
    // encoder.
    let ck = tempfile::tempdir().expect("tempdir");
    unet.save_checkpoint(ck.path(), 1.0).expect("checkpoint");
    let mut resumed = Trainer::resume(ck.path(), &dev).expect("resume");
    assert_eq!(resumed.config.networks, TrainNetworks::Unet);
    for _ in 0..3 {
        let (a, b) = (
            unet.train_step(&data).expect("step"),
            resumed.train_step(&data).expect("step"),
        );
        assert_eq!(a.loss_eps, b.loss_eps);
    }
}

#[test]
fn a_sketch_only_run_learns_the_coarse_volumes_from_the_kept_codes() {
    let data = Toy::new();
    let dev = Device::Cpu;
    // The toy volumes are 8^3: a representation whose coarse level is 8^3.
    let mut model = tiny_model();
    model.representation.resolution = 32;
    let (base_dir, before) = trained_folder_of(model, &data, &dev);
    let cfg = TrainConfig {
        networks: TrainNetworks::Sketch,
        batch_size: 4,
        adamw: AdamWConfig {
            lr: 1e-2,
            ..AdamWConfig::default()
        },
        ..train_config()
    };
    // A model without a sketch has none to train.
    let err = Trainer::from_model(base_dir.path(), cfg.clone(), &dev)
        .err()
        .expect("no sketch weights");
    assert!(err.to_string().contains("Sketch"), "{err}");
    let sketch = SketchConfig::tiny(2, 4);
    let mut t = Trainer::from_model_with_sketch(base_dir.path(), sketch.clone(), cfg, &dev)
        .expect("from model");
    assert!(t.opt.params().iter().all(|(k, _)| k.starts_with("sketch.")));
    // The other runs keep a sketch: it learns from the codes alone.
    for networks in [
        TrainNetworks::All,
        TrainNetworks::Detail,
        TrainNetworks::Diffusion,
        TrainNetworks::Unet,
    ] {
        assert!(!networks.trains("sketch.project.weight"), "{networks:?}");
    }
    let mut losses = Vec::new();
    for _ in 0..60 {
        let s = t.train_step(&data).expect("step");
        assert_eq!(s.loss_detail, 0.0);
        losses.push(s.loss_eps);
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        mean(&losses[50..]) < 0.5 * mean(&losses[..10]),
        "{} -> {}",
        mean(&losses[..10]),
        mean(&losses[50..])
    );
    // The sketch's error is the MSE of its estimate from the kept encoder's code.
    let model = t.model();
    let x0 = data.items[1].unsqueeze(0).expect("batch of one");
    let z = model.encoder.forward(&x0).expect("code");
    let estimate = model.sketch.as_ref().expect("sketch").forward(&z);
    let err = (estimate.expect("estimate") - &x0)
        .and_then(|d| d.sqr()?.mean_all()?.to_scalar::<f32>())
        .expect("error");
    assert!(err < mean(&losses[..10]), "{err}");
    // The export adds the sketch and keeps every other tensor bit for bit; it loads with the
    // sketch in its config.
    let out = tempfile::tempdir().expect("tempdir");
    t.export(out.path(), DType::F32, true).expect("export");
    let after = folder_tensors(out.path());
    for (k, v) in &before {
        assert_eq!(&after[k], v, "{k} changed");
    }
    assert!(after.keys().any(|k| k.starts_with("sketch.")));
    let loaded = ShapeModel::load(out.path(), &dev).expect("loads");
    assert_eq!(loaded.config.sketch, Some(sketch.clone()));
    // A sketch run started again from that folder loads its sketch (instead of a fresh one).
    let cfg = TrainConfig {
        networks: TrainNetworks::Sketch,
        ..train_config()
    };
    let again = Trainer::from_model_with_sketch(out.path(), sketch, cfg, &dev).expect("again");
    let exported = tempfile::tempdir().expect("tempdir");
    again
        .export(exported.path(), DType::F32, true)
        .expect("export");
    assert_eq!(folder_tensors(exported.path()), after);
}
