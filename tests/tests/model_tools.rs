//! End-to-end: `cns-edit render` draws shapes headless on the CPU; `cns-edit eval-recon`
//! scores the shipped bench model on validation benches it never trained on, and
//! `cns-edit eval-samples` judges its prior samples against them.

use cns_edit_engine::geometry::{export, primitives};
use cns_edit_tests::{repo_root, shared_data};

#[test]
fn render_draws_a_grid_and_keeps_existing_files() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let obj = tmp.path().join("bench.obj");
    export::save_mesh(&primitives::demo_bench(), &obj, false).expect("demo mesh");
    let png = tmp.path().join("grid.png");
    let render = |force: bool| {
        let mut args = vec![
            "cns-edit".to_string(),
            "render".into(),
            obj.display().to_string(),
            obj.display().to_string(),
            obj.display().to_string(),
            "--out".into(),
            png.display().to_string(),
            "--tile".into(),
            "96".into(),
            "--res".into(),
            "32".into(),
        ];
        if force {
            args.push("--force".into());
        }
        cns_edit_app::cli::run_args(args)
    };
    render(false).expect("render");
    let grid = image::open(&png).expect("PNG").to_rgba8();
    // Three tiles: two columns, two rows, two-pixel gaps.
    assert_eq!((grid.width(), grid.height()), (2 * 96 + 2, 2 * 96 + 2));
    // The shape is drawn: the centre of the first tile differs from its corner (background).
    let centre = grid.get_pixel(48, 48).0;
    let corner = grid.get_pixel(1, 1).0;
    let d: i32 = (0..3)
        .map(|c| (centre[c] as i32 - corner[c] as i32).abs())
        .sum();
    assert!(d > 30, "centre {centre:?} vs corner {corner:?}");
    let before = std::fs::read(&png).expect("png bytes");
    let err = render(false).expect_err("refuses to overwrite");
    assert!(format!("{err:#}").contains("--force"), "{err:#}");
    assert_eq!(
        std::fs::read(&png).expect("png bytes"),
        before,
        "file untouched"
    );
    render(true).expect("render --force");
    let bad = tmp.path().join("broken.obj");
    std::fs::write(&bad, "v 0 0 nan\nf 1 1 1\n").expect("write");
    let err = cns_edit_app::cli::run_args([
        "cns-edit",
        "render",
        &bad.display().to_string(),
        "--out",
        &tmp.path().join("x.png").display().to_string(),
    ])
    .expect_err("broken input");
    assert!(format!("{err:#}").contains("broken.obj"), "{err:#}");
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn eval_recon_scores_the_shipped_model() {
    let Some(data) = shared_data("eval_recon_scores_the_shipped_model") else {
        return;
    };
    let model = repo_root().join("assets/models/bench");
    assert!(
        model.join("config.json").is_file(),
        "the shipped bench model is missing from {}",
        model.display()
    );
    let tmp = tempfile::tempdir().expect("tempdir");
    let iou = eval_recon(&model, &data, tmp.path(), "60", "2");
    for mode in ["coarse", "detail", "renoise", "invert", "generate"] {
        let v = iou(mode);
        assert!((0.0..=1.0).contains(&v), "{mode}: IoU {v}");
    }
    // The trained detail decoder adds back thin parts the coarse volume loses.
    assert!(
        iou("detail") > iou("coarse"),
        "detail {} vs coarse {}",
        iou("detail"),
        iou("coarse")
    );
}

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn eval_samples_judges_the_shipped_model_and_keeps_existing_files() {
    let Some(data) = shared_data("eval_samples_judges_the_shipped_model_and_keeps_existing_files")
    else {
        return;
    };
    let tmp = tempfile::tempdir().expect("tempdir");
    let json = tmp.path().join("samples.json");
    let grid = tmp.path().join("grid.png");
    let run = |force: bool| {
        let mut args = vec![
            "cns-edit".to_string(),
            "eval-samples".into(),
            "--data".into(),
            data.display().to_string(),
            "--cache".into(),
            tmp.path().join("cache").display().to_string(),
            "--max-shapes".into(),
            "60".into(),
            "--count".into(),
            "3".into(),
            "--steps".into(),
            "2".into(),
            "--points".into(),
            "200".into(),
            "--json".into(),
            json.display().to_string(),
            "--grid".into(),
            grid.display().to_string(),
        ];
        if force {
            args.push("--force".into());
        }
        cns_edit_app::cli::run_args(args)
    };
    run(false).expect("eval-samples");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report")).expect("JSON");
    assert_eq!(report["drawn"], 3);
    let references = report["references"].as_u64().expect("references");
    assert!((1..=3).contains(&references), "{report}");
    for key in ["cov", "nna"] {
        let v = report[key].as_f64().expect(key);
        assert!((0.0..=1.0).contains(&v), "{key} {v}");
    }
    assert!(report["mmd"].as_f64().expect("mmd") > 0.0, "{report}");
    assert_eq!(
        (&report["eta"], &report["guidance"]),
        (&serde_json::json!(1.0), &serde_json::json!(2.0)),
        "the bench model's sampler.json chooses the DDPM posterior's noise and code guidance"
    );
    for side in ["sample_parts", "reference_parts"] {
        let share = report[side]["largest_share"].as_f64().expect(side);
        assert!(share > 0.0 && share <= 1.0, "{side}: {report}");
        assert!(
            report[side]["components"].as_f64().expect(side) >= 1.0,
            "{report}"
        );
    }
    assert!(grid.is_file());
    // Existing outputs are kept unless --force.
    let err = run(false).expect_err("outputs exist");
    assert!(format!("{err:#}").contains("--force"), "{err:#}");
    run(true).expect("eval-samples --force");
}

/// The shipped chair model: its default latent decodes to the demo chair it was encoded from,
/// and `eval-recon` on validation chairs it never trained on reconstructs them.
#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn the_shipped_chair_model_reconstructs_chairs() {
    let model_dir = repo_root().join("assets/models/chair");
    assert!(
        model_dir.join("config.json").is_file(),
        "the shipped chair model is missing from {}",
        model_dir.display()
    );
    let tmp = tempfile::tempdir().expect("tempdir");
    // The demo chair's latent, decoded by the CLI, against the demo chair's own TSDF.
    let mesh = tmp.path().join("chair.obj");
    cns_edit_app::cli::run_args([
        "cns-edit",
        "decode",
        &model_dir
            .join("latents/demo_chair.cnslatent")
            .display()
            .to_string(),
        "--model",
        &model_dir.display().to_string(),
        "--out",
        &mesh.display().to_string(),
    ])
    .expect("decode the demo chair");
    let params = cns_edit_engine::geometry::tsdf::TsdfParams::with_resolution(64);
    let truth = cns_edit_engine::geometry::tsdf::tsdf_from_mesh(&primitives::demo_chair(), &params)
        .expect("demo chair TSDF");
    let loaded = cns_edit_engine::geometry::import::load_mesh(&mesh).expect("decoded mesh");
    let decoded =
        cns_edit_engine::geometry::tsdf::tsdf_from_mesh(&loaded, &params).expect("decoded TSDF");
    let iou = cns_edit_engine::measure::iou(&truth, &decoded);
    assert!(iou > 0.6, "demo chair round trip IoU {iou}");
    let Some(data) = shared_data("the_shipped_chair_model_reconstructs_chairs") else {
        return;
    };
    let iou = eval_recon(&model_dir, &data, tmp.path(), "40", "4");
    // Chairs are 32^3 occupancy: the coarse volume keeps nearly all of a chair, and the edit
    // engine's decode (inversion to t = 200 and back) keeps most of it.
    assert!(iou("coarse") > 0.85, "coarse {}", iou("coarse"));
    assert!(iou("invert") > 0.75, "invert {}", iou("invert"));
}

/// Runs `cns-edit eval-recon` with `model` on the first 2 validation shapes of the first
/// `max_shapes` of its category, `steps` DDIM steps, caching under `tmp`; asserts the report
/// covers 2 shapes (components and thin shares included) and returns the IoU by decode mode
/// over all of them.
fn eval_recon(
    model: &std::path::Path,
    data: &std::path::Path,
    tmp: &std::path::Path,
    max_shapes: &str,
    steps: &str,
) -> impl Fn(&str) -> f64 {
    let json = tmp.join("recon.json");
    cns_edit_app::cli::run_args([
        "cns-edit",
        "eval-recon",
        "--model",
        &model.display().to_string(),
        "--data",
        &data.display().to_string(),
        "--cache",
        &tmp.join("cache").display().to_string(),
        "--max-shapes",
        max_shapes,
        "--limit",
        "2",
        "--steps",
        steps,
        "--chamfer-samples",
        "500",
        "--json",
        &json.display().to_string(),
    ])
    .expect("eval-recon");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report")).expect("JSON");
    assert_eq!(report["shapes"], 2);
    let groups = report["groups"].as_array().expect("groups");
    assert_eq!(groups.len(), 2, "all and slatted");
    assert_eq!(groups[0]["shapes"], 2);
    assert!(groups[1]["shapes"].as_u64().expect("slatted count") <= 2);
    for shape in report["per_shape"].as_array().expect("per_shape") {
        // Every validation shape has a solid, and its thin share is a share.
        assert!(shape["components"].as_u64().expect("components") >= 1);
        let thin = shape["thin_fraction"].as_f64().expect("thin fraction");
        assert!((0.0..=1.0).contains(&thin), "thin fraction {thin}");
    }
    let all = groups[0]["modes"].clone();
    move |mode: &str| {
        all.as_array()
            .expect("modes")
            .iter()
            .find(|s| s["mode"] == mode)
            .and_then(|s| s["iou"].as_f64())
            .expect("mode in summary")
    }
}
