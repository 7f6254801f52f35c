use super::*;
use crate::cns::test_support::tiny_model;
use crate::geometry::primitives;

fn sphere(n: usize) -> Volume {
    let proto = Volume::filled(n, 0.0);
    Volume::from_fn(n, |i, j, k| {
        primitives::sphere_sdf(proto.cell_center(i, j, k), Vec3::ZERO, 0.5).clamp(-0.1, 0.1)
    })
}

fn engine(config: EditConfig) -> EditEngine {
    EditEngine::new(tiny_model(), config).expect("engine")
}

fn quick() -> EditConfig {
    EditConfig {
        cns: CnsConfig {
            max_steps: 6,
            ..CnsConfig::default()
        },
        refine_steps: 2,
        decode_steps: 2,
        inversion_steps: 2,
        preview_interval: 0.0,
        ..EditConfig::default()
    }
}

#[test]
fn load_edit_and_chain_with_the_tiny_model() {
    let e = engine(quick());
    assert_eq!(e.grid().feature_cells, 16);
    let mut calls = Vec::new();
    let shape = e
        .from_volume(&sphere(64), &mut |done, total| {
            calls.push((done, total));
            Ok(())
        })
        .expect("loads");
    assert_eq!(calls.len(), e.load_steps());
    assert_eq!(calls.last(), Some(&(e.load_steps(), e.load_steps())));
    assert_eq!(shape.latent.x_t_dims, [1, 8, 16, 16, 16]);
    assert_eq!(shape.latent.z.len(), 16);
    // The state shows the input itself; the model's reconstruction sits beside it.
    assert_eq!(*shape.volume, sphere(64));
    assert_eq!(shape.model_volume.n, 64);
    // The same latent decodes to the same volume.
    let again = e.from_latent(&shape.latent).expect("decodes");
    assert_eq!(again.model_volume.data, shape.model_volume.data);
    assert_eq!(
        again.volume.data, shape.model_volume.data,
        "no exact shape: the decode"
    );
    // Any document resolution is taken (the model sees it resampled); a tiny one is not.
    let coarse = e
        .from_volume(&sphere(32), &mut |_, _| Ok(()))
        .expect("32^3");
    assert_eq!(coarse.volume.n, 32);
    assert_eq!(coarse.model_volume.n, 64);
    assert!(e.from_volume(&sphere(2), &mut |_, _| Ok(())).is_err());

    let ops = [Operation::Copy {
        region: Region::Box {
            min: Vec3::new(-0.5, -0.25, -0.25),
            max: Vec3::new(-0.1, 0.25, 0.25),
        },
        displacement: Vec3::new(0.5, 0.0, 0.0),
    }];
    let mut steps = Vec::new();
    let (edited, outcome) = e
        .apply_detailed(&shape, &ops, None, &mut |p| {
            assert!(p.preview.is_some(), "a preview every step by default");
            steps.push(p.step);
            Ok(())
        })
        .expect("edits");
    // Step 0 is the exact proposal's preview.
    assert_eq!(steps, (0..=outcome.steps).collect::<Vec<_>>());
    assert!(outcome.steps <= 6);
    assert!(outcome.first_preview.is_some());
    // The default optimises x_t near the edit only; the paper's variant moves z only.
    assert_ne!(edited.latent.x_t, shape.latent.x_t, "the edit moved x_t");
    assert_eq!(edited.latent.z, shape.latent.z, "x_t-only edits keep z");
    let changed: Vec<usize> = (0..shape.latent.x_t.len())
        .filter(|&i| edited.latent.x_t[i] != shape.latent.x_t[i])
        .collect();
    assert!(
        changed.len() < shape.latent.x_t.len() / 4,
        "x_t changed in {} of {} values, not just near the edit",
        changed.len(),
        shape.latent.x_t.len()
    );
    // Previews at most every `preview_interval`: with a long one, the proposal's and the
    // first step's only.
    let slow = engine(EditConfig {
        preview_interval: 1000.0,
        ..quick()
    });
    let mut previews = Vec::new();
    let (_, outcome) = slow
        .apply_detailed(&shape, &ops, None, &mut |p| {
            if p.preview.is_some() {
                previews.push(p.step);
            }
            Ok(())
        })
        .expect("edits");
    assert!(outcome.steps >= 1);
    assert_eq!(previews, vec![0, 1], "{} steps", outcome.steps);
    let mut paper = quick();
    paper.cns.variables = crate::cns::OptimizedVariables::Z;
    let (by_z, _) = engine(paper)
        .apply_detailed(&shape, &ops, None, &mut |_| Ok(()))
        .expect("edits by z");
    assert_eq!(by_z.latent.x_t, shape.latent.x_t, "z-only edits keep x_t");
    assert_ne!(by_z.latent.z, shape.latent.z, "the z-only edit moved z");
    // Cancel on the second call (the first optimisation step): two calls seen, then
    // Cancelled.
    let mut seen = 0;
    let err = e
        .apply(&shape, &ops, &mut |_| {
            seen += 1;
            if seen == 2 {
                Err(Error::Cancelled)
            } else {
                Ok(())
            }
        })
        .expect_err("cancelled");
    assert!(matches!(err, Error::Cancelled));
    assert_eq!(seen, 2);
    // A bad spec fails before any step.
    let bad = [Operation::Delete {
        region: Region::Box {
            min: Vec3::splat(2.0),
            max: Vec3::splat(3.0),
        },
    }];
    let err = e
        .apply(&shape, &bad, &mut |_| panic!("no step may run"))
        .expect_err("bad region");
    assert!(err.to_string().contains("operation 1 (delete)"), "{err}");
    assert!(err.to_string().contains("field `region`"), "{err}");
}

#[test]
fn the_load_fits_the_coarse_volume_and_corrects_x_t_towards_it() {
    // The tiny model's detail decoder is random: its decode of the true coarse volume is the
    // shape disturbed. The load's fit and the x_t correction bring the latent's decode
    // closer to the input, each on its own.
    let input = {
        let proto = Volume::filled(64, 0.0);
        Volume::from_fn(64, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            let body = primitives::cuboid_sdf(p, Vec3::splat(-0.4), Vec3::splat(0.4));
            let plate =
                primitives::cuboid_sdf(p, Vec3::new(-0.6, 0.47, -0.5), Vec3::new(0.6, 0.53, 0.5));
            body.min(plate).clamp(-0.1, 0.1)
        })
    };
    let iou_with = |steps: usize, rounds: usize| {
        let e = engine(EditConfig {
            coarse_fit: CoarseFitConfig {
                steps,
                ..CoarseFitConfig::default()
            },
            inversion_rounds: rounds,
            ..quick()
        });
        let mut calls = 0;
        let state = e
            .from_volume(&input, &mut |_, _| {
                calls += 1;
                Ok(())
            })
            .expect("loads");
        assert_eq!(calls, e.load_steps(), "{steps} fit steps, {rounds} rounds");
        crate::measure::iou(&state.model_volume, &input)
    };
    let plain = iou_with(0, 0);
    let fitted = iou_with(40, 0);
    let corrected = iou_with(40, 1);
    assert!(fitted > plain + 0.01, "fit: {plain} -> {fitted}");
    assert!(corrected > fitted, "correction: {fitted} -> {corrected}");
}

#[test]
fn drag_tracks_and_protect_and_inversion_run() {
    let e = engine(EditConfig {
        x_t_method: XtMethod::DdimInversion,
        ..quick()
    });
    let shape = e
        .from_volume(&sphere(64), &mut |_, _| Ok(()))
        .expect("loads");
    let drag = [Operation::Drag {
        handle: Vec3::new(0.5, 0.0, 0.0),
        target: Vec3::new(0.75, 0.0, 0.0),
    }];
    let protect = Region::Box {
        min: Vec3::splat(-1.0),
        max: Vec3::new(-0.2, 1.0, 1.0),
    };
    let (_, outcome) = e
        .apply_detailed(&shape, &drag, Some(&protect), &mut |_| Ok(()))
        .expect("drags");
    assert_eq!(outcome.drag_points.len(), 1);
    // Tracking moves at most r2 per step from the handle.
    let cell = e.grid().feature_cell_size();
    let moved = outcome.drag_points[0].distance(Vec3::new(0.5, 0.0, 0.0));
    assert!(moved <= outcome.steps as f32 * 2.0 * cell + 1e-4, "{moved}");
    assert!(matches!(
        outcome.stop,
        StopReason::Goal | StopReason::Budget
    ));
}

#[test]
fn edits_keep_the_input_outside_the_zone_in_every_mode_and_chain() {
    let e = engine(quick());
    // A document at 96^3: finer than the model's 64^3.
    let shape = e
        .from_volume(&sphere(96), &mut |_, _| Ok(()))
        .expect("loads");
    let ops = [Operation::Delete {
        region: Region::Box {
            min: Vec3::new(0.2, -0.6, -0.6),
            max: Vec3::new(0.6, 0.6, 0.6),
        },
    }];
    let truncation = e.model().config.representation.truncation;
    let proposal =
        crate::ops::geometry::proposal(&shape.volume, &ops, truncation).expect("proposal");
    let band = e.config().composite.seam_band;
    let w = composite::zone_weight(&shape.volume, &proposal, &ops, band);
    let outside_kept = |v: &Volume| {
        w.iter()
            .enumerate()
            .filter(|(_, w)| **w == 0.0)
            .all(|(i, _)| v.data[i].to_bits() == shape.volume.data[i].to_bits())
    };
    let (edited, outcome) = e
        .apply_detailed(&shape, &ops, None, &mut |_| Ok(()))
        .expect("composite edit");
    assert_eq!(edited.volume.n, 96);
    assert!(outside_kept(&edited.volume));
    assert!(outcome.composite.components <= outcome.composite.proposal_components);
    assert_eq!(outcome.composite.mode, CompositeMode::Composite);
    // The region is gone: the proposal emptied it, whatever the tiny model did.
    assert!(edited.volume.sample(Vec3::new(0.45, 0.0, 0.0)) > 0.0);
    // A chained edit starts from the composite and keeps it outside its own zone.
    let ops2 = [Operation::Delete {
        region: Region::Box {
            min: Vec3::new(-0.6, -0.6, -0.6),
            max: Vec3::new(-0.3, 0.6, 0.6),
        },
    }];
    let (chained, _) = e
        .apply_detailed(&edited, &ops2, None, &mut |_| Ok(()))
        .expect("chained edit");
    let p2 = crate::ops::geometry::proposal(&edited.volume, &ops2, truncation).expect("proposal");
    let w2 = composite::zone_weight(&edited.volume, &p2, &ops2, band);
    for (i, wi) in w2.iter().enumerate() {
        if *wi == 0.0 {
            assert_eq!(
                chained.volume.data[i].to_bits(),
                edited.volume.data[i].to_bits()
            );
        }
    }
    // Geometry mode: the proposal exactly, no optimisation, the latent re-encoded from it.
    let mut config = quick();
    config.composite.mode = CompositeMode::Geometry;
    let g = engine(config);
    let (geometric, outcome) = g
        .apply_detailed(&shape, &ops, None, &mut |p| {
            assert_eq!(p.step, 0, "geometry mode makes only the proposal's preview");
            Ok(())
        })
        .expect("geometry edit");
    assert_eq!(*geometric.volume, proposal);
    assert_eq!(outcome.steps, 0);
    assert_eq!(outcome.stop, StopReason::Skipped);
    assert_ne!(
        geometric.latent.x_t, shape.latent.x_t,
        "re-encoded from the proposal"
    );
    // Model mode: the whole-shape decode, resampled to the document's resolution.
    let mut config = quick();
    config.composite.mode = CompositeMode::Model;
    let (whole, _) = engine(config)
        .apply_detailed(&shape, &ops, None, &mut |_| Ok(()))
        .expect("model edit");
    assert_eq!(*whole.volume, whole.model_volume.resampled(96));
}

#[test]
fn a_latent_decodes_only_with_the_model_that_made_it() {
    let engine = engine(quick());
    let state = engine
        .from_volume(&sphere(16), &mut |_, _| Ok(()))
        .expect("encodes");
    let ours = engine.model().config.identity();
    assert_eq!(state.latent.model.as_ref(), Some(&ours));
    assert!(engine.from_latent(&state.latent).is_ok());
    // A latent written before latents named their model still opens.
    let unnamed = ShapeLatent {
        model: None,
        ..state.latent.clone()
    };
    assert!(engine.from_latent(&unnamed).is_ok());
    // Another model's latent is refused, naming both.
    let other = ShapeLatent {
        model: Some(crate::model::weights::ModelIdentity {
            category: "chair".into(),
            config_crc32: "deadbeef".into(),
        }),
        ..state.latent.clone()
    };
    let Err(err) = engine.from_latent(&other) else {
        panic!("another model's latent decoded");
    };
    let msg = err.to_string();
    assert!(
        msg.contains("the chair model deadbeef") && msg.contains(&ours.config_crc32),
        "{msg}"
    );
}
