//! The benchmark's tables: one CSV row per case and method, and a markdown summary with a
//! table per operator (method x metric, means over the cases) and one over all cases
//! (preservation, components and seams, the model's share, symmetry, time, plausibility).

use std::fmt::Write as _;

use super::{CaseRun, Method, MethodRun};
use crate::measure::edit_quality::{Matching, Plausibility};

/// Operators in report order (`mixed`: cases combining several).
pub const OPERATORS: [&str; 7] = [
    "drag",
    "delete",
    "copy",
    "resize",
    "rotate",
    "cut_paste",
    "mixed",
];

/// A matching column: its header, what is better, and how to read it from [`Matching`].
struct Column {
    header: &'static str,
    get: fn(&Matching) -> Option<f64>,
}

const DELETE_LEFT: Column = Column {
    header: "occupancy left (lower better)",
    get: |m| m.delete_left,
};
const COPY_IOU: Column = Column {
    header: "copy IoU (higher better)",
    get: |m| m.copy_iou,
};
const RESIZE_ERROR: Column = Column {
    header: "extent ratio error (lower better)",
    get: |m| m.resize_error,
};
const DRAG_DISTANCE: Column = Column {
    header: "target distance (lower better)",
    get: |m| m.drag_distance,
};
const ROTATE_ERROR: Column = Column {
    header: "angle error deg (lower better)",
    get: |m| m.rotate_error,
};

fn columns(operator: &str) -> Vec<Column> {
    match operator {
        "drag" => vec![DRAG_DISTANCE],
        "delete" => vec![DELETE_LEFT],
        "copy" => vec![COPY_IOU],
        "resize" => vec![RESIZE_ERROR],
        "rotate" => vec![ROTATE_ERROR],
        "cut_paste" => vec![COPY_IOU, DELETE_LEFT],
        _ => vec![
            DRAG_DISTANCE,
            DELETE_LEFT,
            COPY_IOU,
            RESIZE_ERROR,
            ROTATE_ERROR,
        ],
    }
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.5}")).unwrap_or_default()
}

/// The CSV header of [`csv`].
pub const CSV_HEADER: &str = "case,key,id,name,operator,method,delete_left,copy_iou,\
resize_error,drag_distance,rotate_error,keep_iou,keep_chamfer,keep_iou_recon,\
keep_chamfer_recon,symmetry_error,secs,setup_secs,steps,input_components,components,\
keep_iou_outside,outside_exact,seam_jump,input_jump,model_share,flipped_cells";

fn quoted(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "\"\""))
}

/// One row per case and method.
pub fn csv(cases: &[CaseRun]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    for c in cases {
        for r in &c.runs {
            let m = &r.matching;
            let _ = writeln!(
                out,
                "{},{},{},{},{},{},{},{},{},{},{},{:.5},{},{:.5},{},{},{:.3},{:.3},{},{},{},{:.5},{},{},{},{},{}",
                c.index,
                c.key,
                c.case.id,
                quoted(&c.case.name),
                c.case.operator(),
                r.method.name(),
                opt(m.delete_left),
                opt(m.copy_iou),
                opt(m.resize_error),
                opt(m.drag_distance),
                opt(m.rotate_error),
                r.preservation.iou,
                opt(r.preservation.chamfer),
                r.preservation_recon.iou,
                opt(r.preservation_recon.chamfer),
                opt(r.symmetry_error),
                r.secs,
                r.setup_secs,
                r.steps.map(|s| s.to_string()).unwrap_or_default(),
                r.joins.input_components,
                r.joins.components,
                r.joins.keep_iou_outside,
                r.joins.outside_exact,
                opt(r.joins.seam_jump),
                opt(r.joins.input_jump),
                r.composite
                    .map(|c| format!("{:.2}", c.model_share))
                    .unwrap_or_default(),
                r.composite
                    .map(|c| c.flipped_cells.to_string())
                    .unwrap_or_default(),
            );
        }
    }
    out
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}"))
        .unwrap_or_else(|| "–".into())
}

fn runs_of<'a>(cases: &'a [&'a CaseRun], method: Method) -> Vec<&'a MethodRun> {
    cases
        .iter()
        .filter_map(|c| c.runs.iter().find(|r| r.method == method))
        .collect()
}

/// The markdown summary: `heading` (a few lines saying what was run), a table per operator
/// and an overall table with the plausibility of each method's edited shapes.
pub fn markdown(
    heading: &str,
    cases: &[CaseRun],
    methods: &[Method],
    plausibility: &[(Method, Option<Plausibility>)],
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "{}\n", heading.trim_end());
    for op in OPERATORS {
        let these: Vec<&CaseRun> = cases.iter().filter(|c| c.case.operator() == op).collect();
        if these.is_empty() {
            continue;
        }
        let cols = columns(op);
        let _ = writeln!(out, "### {op} ({} cases)\n", these.len());
        let mut header = String::from("| method |");
        for c in &cols {
            let _ = write!(header, " {} |", c.header);
        }
        header.push_str(
            " keep IoU | keep Chamfer | keep IoU (vs own recon) | symmetry error | s/edit |",
        );
        let _ = writeln!(out, "{header}");
        let _ = writeln!(out, "|{}", "---|".repeat(cols.len() + 6));
        for &method in methods {
            let runs = runs_of(&these, method);
            if runs.is_empty() {
                continue;
            }
            let mut row = format!("| {} |", method.name());
            for c in &cols {
                let _ = write!(
                    row,
                    " {} |",
                    cell(mean(runs.iter().filter_map(|r| (c.get)(&r.matching))), 4)
                );
            }
            let _ = write!(
                row,
                " {} | {} | {} | {} | {} |",
                cell(mean(runs.iter().map(|r| r.preservation.iou)), 4),
                cell(mean(runs.iter().filter_map(|r| r.preservation.chamfer)), 5),
                cell(mean(runs.iter().map(|r| r.preservation_recon.iou)), 4),
                cell(mean(runs.iter().filter_map(|r| r.symmetry_error)), 4),
                cell(mean(runs.iter().map(|r| r.secs)), 2),
            );
            let _ = writeln!(out, "{row}");
        }
        out.push('\n');
    }
    let all: Vec<&CaseRun> = cases.iter().collect();
    let _ = writeln!(out, "### all cases ({})\n", all.len());
    let _ = writeln!(
        out,
        "| method | keep IoU | keep Chamfer | keep IoU outside the composite zone | cases bit-exact outside | cases with more components than the input | seam normal jump (input's own) | model share | symmetry error | s/edit | s/shape setup | MMD (lower better) | 1-NNA (0.5 best) |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for &method in methods {
        let runs = runs_of(&all, method);
        if runs.is_empty() {
            continue;
        }
        let p = plausibility
            .iter()
            .find(|(m, _)| *m == method)
            .and_then(|(_, p)| *p);
        let setups: Vec<f64> = runs
            .iter()
            .map(|r| r.setup_secs)
            .filter(|s| *s > 0.0)
            .collect();
        let n = runs.len();
        let exact = runs.iter().filter(|r| r.joins.outside_exact).count();
        let more = runs
            .iter()
            .filter(|r| r.joins.components > r.joins.input_components)
            .count();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {exact}/{n} | {more}/{n} | {} ({}) | {} | {} | {} | {} | {} | {} |",
            method.name(),
            cell(mean(runs.iter().map(|r| r.preservation.iou)), 4),
            cell(mean(runs.iter().filter_map(|r| r.preservation.chamfer)), 5),
            cell(mean(runs.iter().map(|r| r.joins.keep_iou_outside)), 4),
            cell(mean(runs.iter().filter_map(|r| r.joins.seam_jump)), 4),
            cell(mean(runs.iter().filter_map(|r| r.joins.input_jump)), 4),
            cell(
                mean(
                    runs.iter()
                        .filter_map(|r| r.composite.map(|c| f64::from(c.model_share)))
                ),
                2
            ),
            cell(mean(runs.iter().filter_map(|r| r.symmetry_error)), 4),
            cell(mean(runs.iter().map(|r| r.secs)), 2),
            cell(mean(setups.into_iter()), 2),
            cell(p.map(|p| p.mmd), 5),
            p.and_then(|p| p
                .nna
                .map(|nna| format!("{nna:.3} ({} vs {})", p.edited, p.real)))
                .unwrap_or_else(|| "–".into()),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::suite::EvalCase;
    use crate::geometry::Volume;
    use crate::measure::edit_quality::{Joins, Preservation};
    use crate::ops::{Operation, Region};
    use glam::Vec3;

    fn run(method: Method, left: f64, iou: f64) -> MethodRun {
        MethodRun {
            method,
            volume: Volume::filled(2, 0.1),
            matching: Matching {
                delete_left: Some(left),
                ..Matching::default()
            },
            preservation: Preservation {
                iou,
                chamfer: Some(0.01),
            },
            preservation_recon: Preservation { iou, chamfer: None },
            symmetry_error: None,
            secs: 1.5,
            setup_secs: 0.0,
            steps: None,
            joins: Joins {
                input_components: 1,
                components: 1,
                keep_iou_outside: 1.0,
                outside_exact: method == Method::Geometry,
                seam_jump: None,
                input_jump: Some(0.01),
            },
            composite: None,
        }
    }

    #[test]
    fn tables_hold_one_row_per_run_and_the_means() {
        let case = EvalCase {
            id: "abc".into(),
            name: "delete, \"the\" leg".into(),
            operations: vec![Operation::Delete {
                region: Region::Box {
                    min: Vec3::ZERO,
                    max: Vec3::ONE,
                },
            }],
            protect: None,
            symmetric: false,
        };
        let cases: Vec<CaseRun> = (1..=2)
            .map(|i| CaseRun {
                index: i,
                key: format!("0{i}_delete_abc"),
                case: case.clone(),
                runs: vec![
                    run(Method::Model, 0.1 * i as f64, 0.9),
                    run(Method::Geometry, 0.0, 1.0),
                ],
            })
            .collect();
        let text = csv(&cases);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5);
        assert_eq!(lines[0], CSV_HEADER);
        assert!(
            lines[1].contains("\"delete, \"\"the\"\" leg\""),
            "{}",
            lines[1]
        );
        assert_eq!(
            lines[1].split(',').count(),
            CSV_HEADER.split(',').count() + 1,
            "the quoted name holds one comma"
        );
        let md = markdown("# run", &cases, &[Method::Model, Method::Geometry], &[]);
        assert!(md.contains("### delete (2 cases)"), "{md}");
        // Mean occupancy left of the model: (0.1 + 0.2) / 2.
        assert!(md.contains("| model | 0.1500 | 0.9000 |"), "{md}");
        assert!(md.contains("| geometry | 0.0000 | 1.0000 |"), "{md}");
        assert!(md.contains("| 2/2 | 0/2 |"), "{md}");
        assert!(md.contains("### all cases (2)"), "{md}");
    }
}
