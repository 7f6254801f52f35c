//! End-to-end tests of the edits (issue 5 item 5) on the shipped bench model: delete, copy,
//! resize, drag and rotate judged on geometry (DESIGN §7), cancel and panic safety through the
//! worker, and `cns-edit edit` on the README's spec format.
//!
//! The input is the procedural demo bench through the geometry pipeline at the model's
//! resolution. Every measure compares the edited shape with the unedited reconstruction (the
//! decode of the same latent), so the model's reconstruction error does not count against an
//! edit. Skipped (listed by `scripts/test.sh`) when `assets/models/bench/config.json` is absent,
//! a failure when `CNS_REQUIRE_MODEL` is set.
//!
//! Runtime: the quality tests run the default settings (the paper's budget of 300 steps, the
//! loss, plateau and drag stop rules end them after 1-50 steps of ~0.15 s on 2 cores); they
//! share one encoded shape.

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use cns_edit_engine::candle_core::Device;
use cns_edit_engine::cns::StopReason;
use cns_edit_engine::edit::backend::{EngineBackend, EngineRequest};
use cns_edit_engine::edit::composite::{self, CompositeMode};
use cns_edit_engine::edit::{EditConfig, EditEngine, EditOutcome, ShapeState};
use cns_edit_engine::geometry::tsdf::TsdfParams;
use cns_edit_engine::geometry::{Volume, pipeline, primitives};
use cns_edit_engine::measure::region as regions;
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::ops::{Operation, Region};
use cns_edit_engine::worker::{Event, Worker};
use cns_edit_tests::repo_root;
use glam::Vec3;

fn model_dir() -> PathBuf {
    repo_root().join("assets/models/bench")
}

/// The shipped model, or `None` after saying that `test` is skipped.
fn shipped_model(test: &str) -> Option<ShapeModel> {
    let dir = model_dir();
    if !dir.join("config.json").is_file() {
        let reason = format!("no trained model in {}", dir.display());
        cns_edit_tests::skip(test, cns_edit_tests::Needs::Model, &reason);
        return None;
    }
    Some(ShapeModel::load(&dir, &Device::Cpu).expect("the shipped model loads"))
}

fn test_config() -> EditConfig {
    EditConfig {
        preview_every: 0,
        ..EditConfig::default()
    }
}

/// The demo bench's TSDF at the model's resolution, in its canonical frame.
fn demo_tsdf(model: &ShapeModel) -> Volume {
    let rep = &model.config.representation;
    let params = TsdfParams {
        truncation: rep.truncation,
        ..TsdfParams::with_resolution(rep.resolution)
    };
    let shape = cns_edit_engine::geometry::import::LoadedShape::Mesh(primitives::demo_bench());
    pipeline::shape_tsdf(&shape, &params, &|_, _| {})
        .expect("demo bench TSDF")
        .volume
}

/// One engine and one encoded demo bench for all quality tests.
fn shared(test: &str) -> Option<&'static (EditEngine, ShapeState)> {
    static SHARED: OnceLock<Option<(EditEngine, ShapeState)>> = OnceLock::new();
    let state = SHARED.get_or_init(|| {
        let model = shipped_model("edit tests")?;
        let tsdf = demo_tsdf(&model);
        let engine = EditEngine::new(model, test_config()).expect("engine");
        let shape = engine
            .from_volume(&tsdf, &mut |_, _| Ok(()))
            .expect("encodes the demo bench");
        Some((engine, shape))
    });
    if state.is_none() {
        cns_edit_tests::skip(test, cns_edit_tests::Needs::Model, "no trained model");
    }
    state.as_ref()
}

fn apply(engine: &EditEngine, shape: &ShapeState, op: Operation) -> (ShapeState, EditOutcome) {
    let (state, outcome) = engine
        .apply_detailed(shape, &[op], None, &mut |_| Ok(()))
        .expect("edit runs");
    eprintln!(
        "{} steps ({:?}), loss {:.4} -> {:.4}, optimisation {:.1} s",
        outcome.steps,
        outcome.stop,
        outcome.losses.first().copied().unwrap_or(0.0),
        outcome.losses.last().copied().unwrap_or(0.0),
        outcome.optimize_time.as_secs_f32()
    );
    (state, outcome)
}

fn the_box(min: [f32; 3], max: [f32; 3]) -> Region {
    Region::Box {
        min: Vec3::from(min),
        max: Vec3::from(max),
    }
}

/// The demo bench's left end (two legs, seat and backrest ends), canonical frame.
fn left_end() -> Region {
    the_box([-1.0, -0.6, -0.4], [-0.6, 0.6, 0.4])
}

#[test]
fn delete_empties_the_region_and_keeps_the_rest() {
    let Some((engine, shape)) = shared("delete") else {
        return;
    };
    let region = left_end();
    let (edited, _) = apply(
        engine,
        shape,
        Operation::Delete {
            region: region.clone(),
        },
    );
    let before = regions::occupied_in(&shape.volume, &region);
    let after = regions::occupied_in(&edited.volume, &region);
    let outside = regions::iou_outside(&edited.volume, &shape.volume, &region);
    eprintln!("delete: occupancy {before} -> {after}, IoU outside {outside:.3}");
    assert!(before > 0, "the region must hold part of the shape");
    assert!(
        (after as f64) <= 0.2 * before as f64,
        "delete removed only {:.0}% of the region",
        100.0 * (1.0 - after as f64 / before as f64)
    );
    assert!(outside >= 0.9, "IoU outside the region {outside:.3} < 0.9");
}

#[test]
fn copy_reproduces_the_source_at_the_target() {
    let Some((engine, shape)) = shared("copy") else {
        return;
    };
    // A front-left leg copied a third of the way to the middle.
    let region = the_box([-0.9, -0.55, -0.35], [-0.7, -0.08, -0.15]);
    let shift = Vec3::new(0.5, 0.0, 0.0);
    let (edited, _) = apply(
        engine,
        shape,
        Operation::Copy {
            region: region.clone(),
            displacement: shift,
        },
    );
    let target = the_box([-0.4, -0.55, -0.35], [-0.2, -0.08, -0.15]);
    let iou = regions::iou_shifted(&edited.volume, &target, &shape.volume, shift);
    eprintln!("copy: target IoU with the shifted source {iou:.3}");
    assert!(iou >= 0.5, "copy IoU {iou:.3} < 0.5");
}

#[test]
fn resize_scales_the_region_along_the_axis() {
    let Some((engine, shape)) = shared("resize") else {
        return;
    };
    // A front-left leg stretched down by 1.5 about its top.
    let region = the_box([-0.9, -0.55, -0.35], [-0.7, -0.08, -0.15]);
    let factor = 1.5;
    let (edited, _) = apply(
        engine,
        shape,
        Operation::Resize {
            region: region.clone(),
            anchor: Vec3::new(-0.8, -0.08, -0.25),
            axis: Vec3::Y,
            factor,
        },
    );
    let grown = the_box([-0.9, -0.95, -0.35], [-0.7, -0.08, -0.15]);
    let before = regions::extent_along(&shape.volume, &region, Vec3::Y).expect("leg occupied");
    let after = regions::extent_along(&edited.volume, &grown, Vec3::Y).unwrap_or(0.0);
    let ratio = after / before;
    eprintln!("resize: extent {before:.3} -> {after:.3}, ratio {ratio:.3} (asked {factor})");
    assert!(
        (ratio - factor).abs() <= 0.2 * factor,
        "extent ratio {ratio:.3} not within 20% of {factor}"
    );
}

/// The paper's drag (the `model` path: the whole shape decoded from the optimised latent, the
/// paper's budget of 300 steps), on the demo bench: the handle's feature is tracked to the
/// target and the decoded surface follows it. The product's composite path caps the model at
/// 30 steps, too few for this drag on some trained models (its own test checks that the
/// composite's surface reaches the target); here the tracking has the budget the method sets.
#[test]
fn drag_brings_the_surface_to_the_target() {
    let Some((shared_engine, shape)) = shared("drag") else {
        return;
    };
    // The shared demo bench, edited by an engine that differs only in its composite mode (the
    // encoding does not depend on it).
    let truncation = shared_engine.model().config.representation.truncation;
    let mut config = shared_engine.config().clone();
    config.composite.mode = CompositeMode::Model;
    let engine = EditEngine::new(shared_engine.model().clone(), config).expect("engine");
    // The backrest's top-right corner pulled up into empty space.
    let handle = Vec3::new(0.8, 0.45, 0.28);
    let target = handle + Vec3::new(0.0, 0.25, 0.0);
    let (edited, outcome) = apply(&engine, shape, Operation::Drag { handle, target });
    let cell = engine.grid().feature_cell_size();
    let (before, after) = (
        shape.model_volume.sample(target),
        edited.model_volume.sample(target),
    );
    let tracked = outcome.drag_points[0].distance(target);
    eprintln!(
        "drag: decoded TSDF at the target {before:.3} -> {after:.3}; the handle's feature \
         tracked {tracked:.3} from the target (F cell {cell:.3}), stop {:?}",
        outcome.stop
    );
    assert!(
        before >= 0.9 * truncation,
        "the target was empty space in the reconstruction: {before:.3}"
    );
    assert_eq!(outcome.stop, StopReason::Goal, "the drag reached its goal");
    assert!(
        tracked <= cell,
        "tracked point {tracked:.3} from the target, more than one F cell"
    );
    assert!(
        after < before - 0.1 * truncation,
        "the decoded surface should come closer to the target: TSDF {before:.3} -> {after:.3}"
    );
    // The other end of the backrest stays: the drag is local.
    let far = Vec3::new(-0.6, 0.3, 0.28);
    let (far_before, far_after) = (
        shape.model_volume.sample(far),
        edited.model_volume.sample(far),
    );
    eprintln!("drag: decoded TSDF at the backrest's other end {far_before:.3} -> {far_after:.3}");
    assert!(
        far_before < 0.0 && far_after < 0.0,
        "the other end of the backrest changed"
    );
}

#[test]
fn rotate_turns_the_principal_axis() {
    let Some((engine, shape)) = shared("rotate") else {
        return;
    };
    // A front-left leg turned 30 degrees about z at its top.
    let region = the_box([-0.9, -0.55, -0.35], [-0.7, -0.08, -0.15]);
    let angle = 30.0f32;
    let pivot = Vec3::new(-0.8, -0.08, -0.25);
    let (edited, _) = apply(
        engine,
        shape,
        Operation::Rotate {
            region: region.clone(),
            pivot,
            axis: Vec3::Z,
            angle_degrees: angle,
        },
    );
    let around = the_box([-1.0, -0.6, -0.35], [-0.4, -0.08, -0.15]);
    let (_, before) = regions::principal_axis(&shape.volume, &region).expect("leg occupied");
    let (_, after) = regions::principal_axis(&edited.volume, &around).expect("still occupied");
    let turned = regions::line_angle_degrees(before, after);
    eprintln!("rotate: principal axis turned {turned:.1} degrees (asked {angle})");
    assert!(
        (turned - angle).abs() <= 15.0,
        "turned {turned:.1}, asked {angle}"
    );
}

fn worker(test: &str) -> Option<(Worker<EngineRequest, ShapeState>, Arc<ShapeState>)> {
    let model = shipped_model(test)?;
    let tsdf = demo_tsdf(&model);
    let engine = EditEngine::new(
        model,
        EditConfig {
            refine_steps: 2,
            ..EditConfig::default()
        },
    )
    .expect("engine");
    let shape = engine
        .from_volume(&tsdf, &mut |_, _| Ok(()))
        .expect("encodes");
    let worker = Worker::spawn(EngineBackend::new(engine), || {}).expect("spawns");
    Some((worker, Arc::new(shape)))
}

fn final_event(w: &Worker<EngineRequest, ShapeState>, progress: &mut usize) -> Event<ShapeState> {
    loop {
        match w
            .recv_timeout(Duration::from_secs(120))
            .expect("an event in time")
        {
            Event::Progress { .. } => *progress += 1,
            other => return other,
        }
    }
}

#[test]
fn cancel_stops_an_edit_within_one_step() {
    let Some((worker, shape)) = worker("cancel") else {
        return;
    };
    worker
        .submit(EngineRequest::Edit {
            shape: shape.clone(),
            ops: vec![Operation::Delete { region: left_end() }],
            mode: CompositeMode::Composite,
            symmetry: None,
        })
        .expect("submits");
    let event = worker
        .recv_timeout(Duration::from_secs(120))
        .expect("progress");
    let Event::Progress { step, preview, .. } = event else {
        panic!("expected progress, got {event:?}");
    };
    let first = (step, preview);
    assert_eq!(first.0, 0, "the first report is the exact proposal");
    assert!(
        first.1.is_some_and(|m| !m.is_empty()),
        "the proposal has a preview"
    );
    worker.cancel();
    let mut later = 0;
    let event = final_event(&worker, &mut later);
    assert!(matches!(event, Event::Cancelled { .. }), "{event:?}");
    assert!(later <= 1, "{later} steps reported after the cancel");
    // The worker still serves, and a load produces the shape with its latent.
    worker
        .submit(EngineRequest::Decode {
            latent: shape.latent.clone(),
            exact: Some(shape.volume.clone()),
        })
        .expect("submits");
    let Event::Done { output, .. } = final_event(&worker, &mut 0) else {
        panic!("expected done");
    };
    assert_eq!(output.latent, shape.latent);
    assert!(
        Arc::ptr_eq(&output.volume, &shape.volume),
        "the exact shape is kept"
    );
}

#[test]
fn worker_survives_a_panicking_edit() {
    let Some((worker, shape)) = worker("panic") else {
        return;
    };
    // A state whose volumes have no data: the proposal indexes them and panics.
    let empty = Arc::new(Volume {
        n: 64,
        data: Vec::new(),
    });
    let broken = Arc::new(ShapeState {
        volume: empty.clone(),
        model_volume: empty,
        ..(*shape).clone()
    });
    worker
        .submit(EngineRequest::Edit {
            shape: broken,
            ops: vec![Operation::Delete { region: left_end() }],
            mode: CompositeMode::Composite,
            symmetry: None,
        })
        .expect("submits");
    let event = final_event(&worker, &mut 0);
    let Event::Failed { error, .. } = event else {
        panic!("expected a failure, got {event:?}");
    };
    assert!(error.contains("crashed"), "{error}");
    worker
        .submit(EngineRequest::Decode {
            latent: shape.latent.clone(),
            exact: None,
        })
        .expect("still serving");
    assert!(matches!(final_event(&worker, &mut 0), Event::Done { .. }));
}

/// The README's example of each operator, run through `cns-edit edit` with a short budget:
/// every run writes a validator-clean GLB and a latent that the next run takes as input.
#[test]
fn cli_runs_every_operator_and_chains_latents() {
    if shipped_model("cli edit").is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    // The demo bench in its own frame: ten times larger and off the origin.
    let input = dir.path().join("bench.obj");
    let mut bench = primitives::demo_bench();
    for p in &mut bench.positions {
        *p = *p * 10.0 + Vec3::new(5.0, 2.0, -3.0);
    }
    let (in_min, in_max) = bench.bounds().expect("bounds");
    cns_edit_engine::geometry::export::save_mesh(&bench, &input, false)
        .expect("writes the demo bench");
    let specs = [
        (
            "copy",
            r#"{"op": "copy", "region": {"kind": "box", "min": [-0.9, -0.55, -0.35], "max": [-0.7, -0.08, -0.15]}, "displacement": [0.5, 0, 0]}"#,
        ),
        (
            "delete",
            r#"{"op": "delete", "region": {"kind": "box", "min": [-1.0, -0.6, -0.4], "max": [-0.6, 0.6, 0.4]}}"#,
        ),
        (
            "resize",
            r#"{"op": "resize", "region": {"kind": "box", "min": [-0.9, -0.55, -0.35], "max": [-0.7, -0.08, -0.15]}, "anchor": [-0.8, -0.08, -0.25], "axis": [0, 1, 0], "factor": 1.5}"#,
        ),
        (
            "rotate",
            r#"{"op": "rotate", "region": {"kind": "box", "min": [-0.9, -0.55, -0.35], "max": [-0.7, -0.08, -0.15]}, "pivot": [-0.8, -0.08, -0.25], "axis": [0, 0, 1], "angle_degrees": 30}"#,
        ),
        (
            "cut_paste",
            r#"{"op": "cut_paste", "region": {"kind": "box", "min": [-0.9, -0.55, -0.35], "max": [-0.7, -0.08, -0.15]}, "displacement": [0.5, 0, 0]}"#,
        ),
        (
            "drag",
            r#"{"op": "drag", "handle": [0.8, 0.45, 0.28], "target": [0.8, 0.7, 0.28]}"#,
        ),
    ];
    let mut current = input;
    for (name, json) in specs {
        let spec = dir.path().join(format!("{name}.json"));
        std::fs::write(&spec, json).expect("writes the spec");
        let out = dir.path().join(format!("{name}.glb"));
        let previews = dir.path().join(format!("{name}-previews"));
        cns_edit_app::cli::run_args([
            "cns-edit",
            "edit",
            "--input",
            current.to_str().expect("utf8"),
            "--spec",
            spec.to_str().expect("utf8"),
            "--out",
            out.to_str().expect("utf8"),
            "--previews",
            previews.to_str().expect("utf8"),
            "--max-steps",
            "3",
            "--refine-steps",
            "2",
        ])
        .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert!(out.is_file(), "{name}: no output");
        let latent = out.with_extension("cnslatent");
        assert!(latent.is_file(), "{name}: no latent beside the output");
        assert!(
            std::fs::read_dir(&previews).expect("previews").count() >= 1,
            "{name}: no preview written"
        );
        if let Some((ok, report)) = cns_edit_tests::validate_gltf(&out) {
            assert!(ok, "{name}: glTF validator: {report}");
        }
        current = latent;
    }
    // The chain kept the input's frame, and decoding writes the shape where the input was
    // (the copy keeps the bench's bounds), or in the canonical frame with --canonical.
    let frame_of = |path: &std::path::Path| {
        cns_edit_engine::edit::ShapeLatent::load(path)
            .expect("loads")
            .frame
            .expect("the latent remembers the input's frame")
    };
    let frame = frame_of(&current);
    // Every latent of the chain carries the document's exact shape at the default 128^3.
    let (_, exact) = cns_edit_engine::edit::ShapeLatent::load_shape(&current).expect("loads");
    assert_eq!(exact.expect("the exact TSDF").n, 128);
    assert!((frame.scale - 1.8 / (in_max - in_min).max_element()).abs() < 1e-4);
    let copied = dir.path().join("copy.cnslatent");
    assert_eq!(frame_of(&copied), frame);
    let canonical = (
        frame.canonical_from_input(in_min),
        frame.canonical_from_input(in_max),
    );
    for (flag, lo, hi) in [
        (None, in_min, in_max),
        (Some("--canonical"), canonical.0, canonical.1),
    ] {
        let obj = dir
            .path()
            .join(format!("decoded{}.obj", flag.unwrap_or("")));
        let mut args = vec![
            "cns-edit".to_string(),
            "decode".into(),
            copied.to_string_lossy().into_owned(),
            "--out".into(),
            obj.to_string_lossy().into_owned(),
        ];
        args.extend(flag.map(String::from));
        cns_edit_app::cli::run_args(args).expect("decodes");
        let mesh = cns_edit_engine::geometry::import::load_mesh(&obj).expect("reads the OBJ");
        let (min, max) = mesh.bounds().expect("bounds");
        let slack = 0.15 * (hi - lo).max_element();
        assert!(
            (min - lo).abs().max_element() < slack && (max - hi).abs().max_element() < slack,
            "{flag:?}: bounds {min:?}..{max:?}, expected about {lo:?}..{hi:?}"
        );
    }
    // No silent overwrite.
    let spec = dir.path().join("drag.json");
    let out = dir.path().join("drag.glb");
    let err = cli_edit(&current, &spec, &out, &[]).expect_err("exists");
    assert!(format!("{err:#}").contains("exists"), "{err:#}");
}

/// Bad specs fail with an error naming the field, before any work (no output written).
#[test]
fn cli_rejects_bad_specs_before_any_work() {
    if shipped_model("cli bad specs").is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let input = demo_bench_obj(dir.path());
    let cases = [
        (
            r#"{"op": "delete", "region": {"kind": "box", "min": [0.3, 0.3, 0.3], "max": [0.31, 0.31, 0.31]}}"#,
            "field `region`",
        ),
        (
            r#"{"op": "delete", "region": {"kind": "box", "min": [2, 2, 2], "max": [3, 3, 3]}}"#,
            "outside the grid",
        ),
        (
            r#"{"op": "copy", "region": {"kind": "box", "min": [-0.5, -0.5, -0.5], "max": [0, 0, 0]}, "displacement": [0, 0, 0]}"#,
            "field `displacement`",
        ),
        (
            r#"{"op": "squash", "region": {"kind": "box", "min": [-0.5, -0.5, -0.5], "max": [0, 0, 0]}}"#,
            "field `op`",
        ),
        (
            r#"{"op": "drag", "handle": [0.1, 0.1, 0.1], "target": [0.1, 0.1, 0.1]}"#,
            "field `target`",
        ),
        (
            r#"{"op": "delete", "region": {"kind": "mask", "n": 2, "cells": [true, false]}}"#,
            "the mask has 2 cells",
        ),
        (
            r#"{"op": "copy", "region": {"kind": "box", "min": [-0.5, -0.5, -0.5], "max": [0, 0, 0]}, "displacement": [1e39, 0, 0]}"#,
            "field `displacement`: 1e39 is out of range",
        ),
        (
            r#"{"op": "delete", "region": {"kind": "mask", "n": 1025, "cells": []}}"#,
            "a mask of n = 1025",
        ),
    ];
    for (json, expected) in cases {
        let spec = dir.path().join("bad.json");
        std::fs::write(&spec, json).expect("writes");
        let out = dir.path().join("bad.glb");
        let start = std::time::Instant::now();
        let err = cli_edit(&input, &spec, &out, &[]).expect_err("bad spec");
        let msg = format!("{err:#}");
        assert!(msg.contains(expected), "{json}: {msg}");
        assert!(!out.exists());
        // Before any work: no TSDF, no encoding (those take seconds).
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "{json}: took {:?}",
            start.elapsed()
        );
    }
}

/// Outputs that cannot be written are refused before any work, and the old files stay: a
/// folder where the latent goes (the latent used to fail only after the old mesh was
/// replaced), a previews folder that is a file.
#[test]
fn cli_refuses_unwritable_outputs_before_any_work() {
    if shipped_model("cli unwritable outputs").is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let input = demo_bench_obj(dir.path());
    let spec = dir.path().join("delete.json");
    std::fs::write(
        &spec,
        r#"{"op": "delete", "region": {"kind": "box", "min": [-0.2, -0.2, -0.2], "max": [0.2, 0.2, 0.2]}}"#,
    )
    .expect("writes");
    let out = dir.path().join("out.glb");
    std::fs::write(&out, b"old mesh").expect("writes");
    std::fs::create_dir(dir.path().join("out.cnslatent")).expect("dir");
    let start = std::time::Instant::now();
    let msg = format!(
        "{:#}",
        cli_edit(&input, &spec, &out, &["--force"]).expect_err("a folder in the way")
    );
    assert!(
        msg.contains("out.cnslatent: a folder is in the way"),
        "{msg}"
    );
    assert_eq!(std::fs::read(&out).expect("reads"), b"old mesh");
    std::fs::remove_dir(dir.path().join("out.cnslatent")).expect("removes");
    let previews = dir.path().join("previews");
    std::fs::write(&previews, b"a file").expect("writes");
    let previews_arg = previews.to_string_lossy().into_owned();
    let msg = format!(
        "{:#}",
        cli_edit(
            &input,
            &spec,
            &out,
            &["--force", "--previews", &previews_arg]
        )
        .expect_err("previews folder is a file")
    );
    assert!(msg.contains("previews folder"), "{msg}");
    assert_eq!(std::fs::read(&out).expect("reads"), b"old mesh");
    assert!(
        start.elapsed() < Duration::from_secs(5),
        "refused before the work: {:?}",
        start.elapsed()
    );
}

/// `--res` outside 64-256 is refused before any work, naming the option.
#[test]
fn cli_rejects_a_document_resolution_out_of_range() {
    if shipped_model("cli bad res").is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let input = demo_bench_obj(dir.path());
    let spec = dir.path().join("delete.json");
    std::fs::write(
        &spec,
        r#"{"op": "delete", "region": {"kind": "box", "min": [-1.0, -0.6, -0.4], "max": [-0.6, 0.6, 0.4]}}"#,
    )
    .expect("writes");
    for res in ["32", "300"] {
        let out = dir.path().join("out.glb");
        let err = cli_edit(&input, &spec, &out, &["--res", res]).expect_err("bad resolution");
        let msg = format!("{err:#}");
        assert!(msg.contains("--res") && msg.contains("64-256"), "{msg}");
        assert!(!out.exists());
    }
}

/// The composite on the shipped model, at the default document resolution (128^3): for every
/// operator the input is kept bit for bit outside the composite zone, the result has no more
/// solid components than the exact proposal, and a drag reaches its target within one cell.
#[test]
fn composite_keeps_the_input_outside_the_zone_for_every_operator() {
    let Some(model) = shipped_model("composite") else {
        return;
    };
    let rep = model.config.representation.clone();
    let params = TsdfParams {
        truncation: rep.truncation,
        ..TsdfParams::with_resolution(128)
    };
    let shape = cns_edit_engine::geometry::import::LoadedShape::Mesh(primitives::demo_bench());
    let input = pipeline::shape_tsdf(&shape, &params, &|_, _| {})
        .expect("demo bench TSDF")
        .volume;
    let engine = EditEngine::new(model, test_config()).expect("engine");
    let state = engine
        .from_volume(&input, &mut |_, _| Ok(()))
        .expect("encodes");
    assert_eq!(*state.volume, input, "loading does not change the shape");
    let leg = the_box([-0.9, -0.55, -0.35], [-0.7, -0.08, -0.15]);
    let pivot = Vec3::new(-0.8, -0.08, -0.25);
    let ops = [
        Operation::Delete { region: left_end() },
        Operation::Copy {
            region: leg.clone(),
            displacement: Vec3::new(0.5, 0.0, 0.0),
        },
        Operation::Resize {
            region: leg.clone(),
            anchor: pivot,
            axis: Vec3::Y,
            factor: 1.5,
        },
        Operation::Rotate {
            region: leg.clone(),
            pivot,
            axis: Vec3::Z,
            angle_degrees: 30.0,
        },
        Operation::CutPaste {
            region: leg,
            displacement: Vec3::new(0.5, 0.0, 0.0),
        },
        Operation::Drag {
            handle: Vec3::new(0.8, 0.45, 0.28),
            target: Vec3::new(0.8, 0.7, 0.28),
        },
    ];
    let band = engine.config().composite.seam_band;
    for op in ops {
        let name = op.name();
        let (edited, outcome) = apply(&engine, &state, op.clone());
        let c = outcome.composite;
        eprintln!("{name}: {c:?}");
        assert_eq!(edited.volume.n, 128);
        let proposal = cns_edit_engine::ops::geometry::proposal(
            &input,
            std::slice::from_ref(&op),
            rep.truncation,
        )
        .expect("proposal");
        let w = composite::zone_weight(&input, &proposal, std::slice::from_ref(&op), band);
        let outside = w.iter().filter(|x| **x == 0.0).count();
        assert!(outside > input.data.len() / 2, "{name}: the zone is local");
        for (i, wi) in w.iter().enumerate() {
            if *wi == 0.0 {
                assert_eq!(
                    edited.volume.data[i].to_bits(),
                    input.data[i].to_bits(),
                    "{name}: cell {i} outside the zone changed"
                );
            }
        }
        assert!(
            c.components <= c.proposal_components,
            "{name}: {} components, the proposal has {}",
            c.components,
            c.proposal_components
        );
        if let Operation::Drag { target, .. } = op {
            let at = edited.volume.sample(target);
            assert!(
                at <= input.voxel_size(),
                "{name}: TSDF {at:.3} at the target, more than one cell"
            );
        }
    }
}

/// Runs `cns-edit edit --input INPUT --spec SPEC --out OUT EXTRA...`.
fn cli_edit(
    input: &std::path::Path,
    spec: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> anyhow::Result<()> {
    let mut args = vec![
        "cns-edit".to_string(),
        "edit".into(),
        "--input".into(),
        input.to_string_lossy().into_owned(),
        "--spec".into(),
        spec.to_string_lossy().into_owned(),
        "--out".into(),
        out.to_string_lossy().into_owned(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    cns_edit_app::cli::run_args(args)
}

/// The demo bench written as `bench.obj` in `dir`.
fn demo_bench_obj(dir: &std::path::Path) -> PathBuf {
    let input = dir.join("bench.obj");
    cns_edit_engine::geometry::export::save_mesh(&primitives::demo_bench(), &input, false)
        .expect("writes the demo bench");
    input
}
