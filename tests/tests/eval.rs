//! End-to-end: `cns-edit eval` (issue 7) runs the first cases of the shipped suite on the
//! shipped bench model with every method (composite, model, wavelet, geometry) and writes the
//! CSV, the markdown summary and one render per case; the geometric proposal's CSG delete must
//! empty its region, and the composite must keep the input bit for bit outside its zone.
//!
//! Reported as ignored when `../shared/data` is absent (a build error when `CNS_REQUIRE_DATA`
//! is set). Only the first 5 shapes of the dataset are prepared (the suite's first cases use the
//! validation shape among them) and our optimisation runs 3 steps, so this checks the
//! harness, not the quality of the edits.

use cns_edit_tests::{repo_root, shared_data};

#[test]
#[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
fn eval_runs_two_cases_with_every_method() {
    let Some(data) = shared_data("eval_runs_two_cases_with_every_method") else {
        return;
    };
    let model = repo_root().join("assets/models/bench");
    assert!(
        model.join("config.json").is_file(),
        "the shipped bench model is missing from {}",
        model.display()
    );
    let suite = repo_root().join("assets/eval/bench_suite.json");
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("eval");
    let run = |extra: &[&str]| {
        let mut args: Vec<String> = [
            "cns-edit",
            "eval",
            "--suite",
            &suite.display().to_string(),
            "--out",
            &out.display().to_string(),
            "--data",
            &data.display().to_string(),
            "--cache",
            &tmp.path().join("cache").display().to_string(),
            "--model",
            &model.display().to_string(),
            "--max-shapes",
            "5",
            "--limit",
            "2",
            "--max-steps",
            "3",
            "--refine-steps",
            "2",
            "--chamfer-samples",
            "300",
            "--plausibility-samples",
            "64",
            "--tile",
            "64",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.extend(extra.iter().map(|s| s.to_string()));
        cns_edit_app::cli::run_args(args)
    };
    run(&[]).expect("eval runs");

    let csv = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + 2 * 4, "two cases x four methods:\n{csv}");
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    // Case 1 of the suite deletes the left legs; the name holds no comma, so split is safe.
    let warp_delete: Vec<&str> = lines
        .iter()
        .find(|l| l.starts_with("1,") && l.contains(",delete,geometry,"))
        .expect("the geometry row of case 1")
        .split(',')
        .collect();
    let left: f64 = warp_delete[col("delete_left")]
        .parse()
        .expect("occupancy left is a number");
    assert_eq!(left, 0.0, "CSG subtraction leaves nothing in the region");
    let keep: f64 = warp_delete[col("keep_iou")].parse().expect("keep IoU");
    assert!(
        keep > 0.99,
        "the warp baseline keeps the rest exactly: {keep}"
    );
    for line in &lines[1..] {
        let fields: Vec<&str> = line.split(',').collect();
        let iou: f64 = fields[col("keep_iou")].parse().expect("keep IoU");
        assert!((0.0..=1.0).contains(&iou), "{line}");
        if line.contains(",composite,") || line.contains(",geometry,") {
            assert_eq!(fields[col("outside_exact")], "true", "{line}");
            let into: usize = fields[col("keep_iou_outside")]
                .parse::<f64>()
                .map(|v| usize::from(v == 1.0))
                .expect("keep IoU outside");
            assert_eq!(into, 1, "{line}");
        }
    }
    // The composite never has more components than the proposal.
    for case in ["1,", "2,"] {
        let comps = |method: &str| -> usize {
            let row = lines
                .iter()
                .find(|l| l.starts_with(case) && l.contains(&format!(",{method},")))
                .expect("a row");
            row.split(',')
                .nth(col("components"))
                .and_then(|s| s.parse().ok())
                .expect("n")
        };
        assert!(comps("composite") <= comps("geometry"), "case {case}");
    }
    let ours_steps: Vec<usize> = lines
        .iter()
        .filter(|l| l.contains(",composite,"))
        .map(|l| {
            l.split(',')
                .nth(col("steps"))
                .and_then(|s| s.parse().ok())
                .expect("steps")
        })
        .collect();
    assert_eq!(ours_steps.len(), 2);
    assert!(
        ours_steps.iter().all(|&s| (1..=3).contains(&s)),
        "{ours_steps:?}"
    );

    let md = std::fs::read_to_string(out.join("summary.md")).expect("summary.md");
    for needle in [
        "### delete (1 cases)",
        "### copy (1 cases)",
        "| composite |",
        "| model |",
        "| wavelet |",
        "| geometry |",
        "partial run",
    ] {
        assert!(md.contains(needle), "summary lacks {needle:?}:\n{md}");
    }
    let renders: Vec<_> = std::fs::read_dir(out.join("renders"))
        .expect("renders")
        .map(|e| e.expect("entry").path())
        .collect();
    assert_eq!(renders.len(), 2, "{renders:?}");
    for png in &renders {
        let image = image::open(png).expect("a PNG");
        // Input, composite, model, wavelet, geometry side by side.
        assert_eq!(image.width(), 5 * 64 + 4 * 2, "{}", png.display());
    }

    // A second run refuses to overwrite without --force.
    let err = run(&["--methods", "warp"]).expect_err("results exist");
    assert!(format!("{err:#}").contains("--force"), "{err:#}");
}
