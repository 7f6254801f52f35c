//! Edit specs: the JSON files `cns-edit edit --spec` reads. A spec is one operation, a list
//! of operations, or `{"operations": [...], "protect": REGION}`; an operation is an object
//! with its operator in `op` (see [`Operation`]), coordinates in the canonical frame.
//!
//! Parsing names what is wrong: the operation's position, the field, and for an unknown
//! operator the ones that exist. It is strict: a field the spec does not know (a misspelt
//! `"protcet"`, an operation's `"regoin"`) is an error naming it and the nearest known one,
//! never silently ignored; `protect` is read in the single-operation form too; an edit has
//! at most [`MAX_OPERATIONS`] operations.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::ops::symmetry::MirrorAxis;
use crate::ops::{Operation, Region};
use crate::{Error, Result};

/// A parsed edit spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EditSpec {
    /// The operations, applied together in one optimisation.
    pub operations: Vec<Operation>,
    /// A region whose features are held at their start values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protect: Option<Region>,
    /// Symmetric mode: the plane (`"x"`, `"y"` or `"z"`: `x = 0` ... of the canonical frame)
    /// the operations are mirrored across, optimised together, the result made symmetric
    /// where the edit changed it ([`crate::ops::symmetry`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub symmetry: Option<MirrorAxis>,
}

/// The most operations one edit may have (each costs the optimisation's targets and memory;
/// thousands would run for minutes and gigabytes before failing).
pub const MAX_OPERATIONS: usize = 64;

fn invalid(msg: String) -> Error {
    Error::Invalid(msg)
}

/// An error for the fields of `given` that `known` lacks (at `at`), naming the nearest known
/// field; `Ok` when there is none.
fn check_fields<'a>(
    at: &str,
    given: impl IntoIterator<Item = &'a String>,
    known: &[&str],
) -> Result<()> {
    for field in given {
        if known.contains(&field.as_str()) {
            continue;
        }
        let nearest = crate::strict::did_you_mean(field, known);
        return Err(invalid(format!(
            "{at}: unknown field `{field}`{nearest}; known fields: {}",
            known.join(", ")
        )));
    }
    Ok(())
}

/// Parses a region (at `at`), refusing fields a region of its kind does not have.
fn parse_region(value: Value, at: &str) -> Result<Region> {
    let given: Vec<String> = match &value {
        Value::Object(map) => map.keys().cloned().collect(),
        _ => Vec::new(),
    };
    let region: Region =
        serde_json::from_value(value).map_err(|e| invalid(format!("{at}: {e}")))?;
    let known = known_fields(&serde_json::to_value(&region).unwrap_or(Value::Null));
    let known: Vec<&str> = known.iter().map(String::as_str).collect();
    check_fields(at, &given, &known)?;
    Ok(region)
}

/// The field names of a serialised operation or region (its every field: none is skipped).
fn known_fields(value: &Value) -> Vec<String> {
    match value {
        Value::Object(map) => map.keys().cloned().collect(),
        _ => Vec::new(),
    }
}

/// The largest magnitude a spec number may have: coordinates live in the canonical frame
/// ([-1, 1] per axis), so anything this far out is a mistake, and it stays far inside what
/// f32 represents (a 1e39 would become infinite).
pub const MAX_MAGNITUDE: f64 = 1e6;

/// Checks every number under `value` (at `at`, `field` the innermost field name) in f64,
/// before any is narrowed to f32: finite and within [`MAX_MAGNITUDE`].
fn check_numbers(value: &Value, at: &str, field: &str) -> Result<()> {
    match value {
        Value::Number(number) => {
            let v = number.as_f64().unwrap_or(f64::INFINITY);
            if !(v.is_finite() && v.abs() <= MAX_MAGNITUDE) {
                let shown = if v.fract() == 0.0 && v.abs() < 1e15 {
                    format!("{v}")
                } else {
                    format!("{v:e}")
                };
                return Err(invalid(format!(
                    "{at}: field `{field}`: {shown} is out of range (at most {MAX_MAGNITUDE:e} in \
                     size; coordinates are in the canonical frame, [-1, 1] per axis)"
                )));
            }
            Ok(())
        }
        Value::Array(items) => items.iter().try_for_each(|v| check_numbers(v, at, field)),
        Value::Object(map) => map.iter().try_for_each(|(k, v)| check_numbers(v, at, k)),
        _ => Ok(()),
    }
}

/// Parses one operation from JSON, naming the bad field.
fn parse_operation(value: Value, index: usize) -> Result<Operation> {
    let at = format!("operation {index}");
    check_numbers(&value, &at, "op")?;
    let Value::Object(map) = &value else {
        return Err(invalid(format!(
            "{at}: expected an object with an `op` field"
        )));
    };
    let op = match map.get("op") {
        None => return Err(invalid(format!("{at}: missing field `op`"))),
        Some(Value::String(s)) => s.clone(),
        Some(other) => {
            return Err(invalid(format!(
                "{at}: field `op` must be a string, got {other}"
            )));
        }
    };
    if !Operation::NAMES.contains(&op.as_str()) {
        return Err(invalid(format!(
            "{at}: field `op`: unknown operator {op:?} (expected one of {})",
            Operation::NAMES.join(", ")
        )));
    }
    let given: Vec<String> = map.keys().cloned().collect();
    let region = map.get("region").cloned();
    let operation: Operation =
        serde_json::from_value(value).map_err(|e| invalid(format!("{at} ({op}): {e}")))?;
    let known = known_fields(&serde_json::to_value(&operation).unwrap_or(Value::Null));
    let known: Vec<&str> = known.iter().map(String::as_str).collect();
    check_fields(&format!("{at} ({op})"), &given, &known)?;
    if let Some(region) = region {
        parse_region(region, &format!("{at} ({op}): field `region`"))?;
    }
    Ok(operation)
}

/// Parses a spec's JSON text.
pub fn parse(text: &str) -> Result<EditSpec> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| invalid(format!("edit spec is not JSON: {e}")))?;
    let take_protect = |map: &mut serde_json::Map<String, Value>| match map.remove("protect") {
        None | Some(Value::Null) => Ok(None),
        Some(p) => {
            check_numbers(&p, "edit spec", "protect")?;
            parse_region(p, "field `protect`").map(Some)
        }
    };
    let take_symmetry = |map: &mut serde_json::Map<String, Value>| match map.remove("symmetry") {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(name)) if MirrorAxis::parse(&name).is_some() => {
            Ok(MirrorAxis::parse(&name))
        }
        Some(other) => Err(invalid(format!(
            "field `symmetry` must be \"x\", \"y\" or \"z\" (the mirror plane x = 0, y = 0 \
             or z = 0), got {other}"
        ))),
    };
    let (list, protect, symmetry) = match value {
        Value::Array(items) => (items, None, None),
        Value::Object(mut map) if map.contains_key("operations") => {
            check_fields(
                "edit spec",
                map.keys(),
                &["operations", "protect", "symmetry"],
            )?;
            let protect = take_protect(&mut map)?;
            let symmetry = take_symmetry(&mut map)?;
            match map.remove("operations") {
                Some(Value::Array(items)) => (items, protect, symmetry),
                _ => {
                    return Err(invalid(
                        "field `operations` must be a list of operations".into(),
                    ));
                }
            }
        }
        Value::Object(mut map) => {
            // One operation; `protect` and `symmetry` may sit beside its fields.
            let protect = take_protect(&mut map)?;
            let symmetry = take_symmetry(&mut map)?;
            (vec![Value::Object(map)], protect, symmetry)
        }
        other => {
            return Err(invalid(format!(
                "edit spec: expected an operation, a list of them or {{\"operations\": [..]}}, \
                 got {other}"
            )));
        }
    };
    if list.len() > MAX_OPERATIONS {
        return Err(invalid(format!(
            "edit spec: {} operations; an edit has at most {MAX_OPERATIONS} (split it into \
             several edits)",
            list.len()
        )));
    }
    if list.is_empty() {
        return Err(invalid("edit spec: no operations".into()));
    }
    let operations = list
        .into_iter()
        .enumerate()
        .map(|(i, v)| parse_operation(v, i + 1))
        .collect::<Result<Vec<_>>>()?;
    Ok(EditSpec {
        operations,
        protect,
        symmetry,
    })
}

/// Reads and parses a spec file (errors name the file).
pub fn load(path: &std::path::Path) -> Result<EditSpec> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text).map_err(|e| Error::import(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn symmetry_names_the_mirror_plane() {
        let bx = r#"{"kind": "box", "min": [-0.9, -0.6, -0.4], "max": [-0.6, 0.6, 0.4]}"#;
        let one = parse(&format!(
            r#"{{"op": "delete", "region": {bx}, "symmetry": "x"}}"#
        ))
        .expect("one operation with symmetry");
        assert_eq!(one.symmetry, Some(MirrorAxis::X));
        let listed = parse(&format!(
            r#"{{"operations": [{{"op": "delete", "region": {bx}}}], "symmetry": "Z"}}"#
        ))
        .expect("the list form");
        assert_eq!(listed.symmetry, Some(MirrorAxis::Z));
        assert_eq!(
            parse(&format!(r#"{{"op": "delete", "region": {bx}}}"#))
                .expect("none")
                .symmetry,
            None
        );
        let err = parse(&format!(
            r#"{{"op": "delete", "region": {bx}, "symmetry": "w"}}"#
        ))
        .expect_err("not a plane")
        .to_string();
        assert!(
            err.contains("field `symmetry`") && err.contains("\"w\""),
            "{err}"
        );
    }

    #[test]
    fn parses_the_three_forms() {
        let one = r#"{"op": "delete", "region": {"kind": "box", "min": [0, 0, 0], "max": [0.2, 0.2, 0.2]}}"#;
        let spec = parse(one).expect("one op");
        assert_eq!(spec.operations.len(), 1);
        assert_eq!(spec.operations[0].name(), "delete");
        let list = r#"[{"op": "drag", "handle": [0, 0, 0], "target": [0.2, 0, 0]},
                       {"op": "copy", "region": {"kind": "box", "min": [0, 0, 0], "max": [0.1, 0.1, 0.1]}, "displacement": [0.3, 0, 0]}]"#;
        let spec = parse(list).expect("list");
        assert_eq!(
            spec.operations[0],
            Operation::Drag {
                handle: Vec3::ZERO,
                target: Vec3::new(0.2, 0.0, 0.0)
            }
        );
        let with = format!(
            r#"{{"operations": {list}, "protect": {{"kind": "box", "min": [-1, -1, -1], "max": [0, 0, 0]}}}}"#
        );
        let spec = parse(&with).expect("object");
        assert_eq!(spec.operations.len(), 2);
        assert!(spec.protect.is_some());
        // Round trip through serde.
        let back: EditSpec =
            serde_json::from_str(&serde_json::to_string(&spec).expect("ser")).expect("de");
        assert_eq!(back, spec);
    }

    #[test]
    fn errors_name_the_operation_and_field() {
        let err = parse(r#"{"op": "explode"}"#).expect_err("unknown");
        let msg = err.to_string();
        assert!(
            msg.contains("field `op`") && msg.contains("explode"),
            "{msg}"
        );
        assert!(msg.contains("cut_paste"), "{msg}");
        let err = parse(r#"[{"op": "delete", "region": {"kind": "box", "min": [0, 0, 0], "max": [1, 1, 1]}}, {"op": "copy", "region": {"kind": "box", "min": [0, 0, 0], "max": [1, 1, 1]}}]"#)
            .expect_err("missing displacement");
        let msg = err.to_string();
        assert!(
            msg.contains("operation 2") && msg.contains("displacement"),
            "{msg}"
        );
        assert!(parse("[]").is_err());
        assert!(parse("{not json").is_err());
        assert!(
            parse(r#"{"region": {}}"#)
                .expect_err("no op")
                .to_string()
                .contains("missing field `op`")
        );
    }

    #[test]
    fn unknown_fields_are_refused_with_the_nearest_known_one() {
        let bx = r#"{"kind": "box", "min": [0, 0, 0], "max": [0.2, 0.2, 0.2]}"#;
        let cases = [
            (
                format!(r#"{{"operations": [{{"op": "delete", "region": {bx}}}], "protcet": {bx}}}"#),
                "unknown field `protcet` (did you mean `protect`?)",
            ),
            (
                format!(r#"{{"op": "delete", "regoin": {bx}}}"#),
                "missing field `region`",
            ),
            (
                format!(r#"{{"op": "delete", "region": {bx}, "factr": 2}}"#),
                "operation 1 (delete): unknown field `factr`; known fields: op, region",
            ),
            (
                r#"{"op": "delete", "region": {"kind": "box", "min": [0, 0, 0], "max": [1, 1, 1], "mx": 2}}"#.to_string(),
                "field `region`: unknown field `mx` (did you mean `max`?)",
            ),
            (
                format!(r#"{{"op": "delete", "region": {bx}, "protect": {{"kind": "box", "min": [0, 0, 0], "maks": [1, 1, 1]}}}}"#),
                "field `protect`",
            ),
        ];
        for (text, expected) in cases {
            let msg = parse(&text).expect_err(&text).to_string();
            assert!(msg.contains(expected), "{text}: {msg}");
        }
        // `protect` beside a single operation is read, not ignored.
        let spec = parse(&format!(
            r#"{{"op": "delete", "region": {bx}, "protect": {bx}}}"#
        ))
        .expect("single op with protect");
        assert!(spec.protect.is_some());
    }

    #[test]
    fn an_edit_has_at_most_max_operations() {
        let op = r#"{"op": "drag", "handle": [0, 0, 0], "target": [0.1, 0, 0]}"#;
        let list = |n: usize| format!("[{}]", vec![op; n].join(","));
        assert_eq!(
            parse(&list(MAX_OPERATIONS))
                .expect("at the cap")
                .operations
                .len(),
            MAX_OPERATIONS
        );
        let msg = parse(&list(10_000)).expect_err("far over").to_string();
        assert!(
            msg.contains("10000 operations") && msg.contains("at most 64"),
            "{msg}"
        );
    }

    /// Numbers are checked in f64 before they become f32: a 1e39 (infinite in f32) or a mask
    /// size whose cube wraps is named, not turned into "the displacement is zero" or a mask
    /// that passes its count check.
    #[test]
    fn numbers_out_of_range_are_named_before_narrowing() {
        let cases = [
            (
                r#"{"op": "copy", "region": {"kind": "box", "min": [0, 0, 0], "max": [0.2, 0.2, 0.2]}, "displacement": [1e39, 0, 0]}"#,
                "operation 1: field `displacement`: 1e39 is out of range",
            ),
            (
                r#"{"op": "delete", "region": {"kind": "mask", "n": 4194304, "cells": []}}"#,
                "operation 1: field `n`: 4194304 is out of range",
            ),
            (
                r#"{"op": "rotate", "region": {"kind": "box", "min": [0, 0, 0], "max": [0.2, 0.2, 0.2]}, "axis": [0, 1, 0], "angle_degrees": -1e300, "pivot": [0, 0, 0]}"#,
                "field `angle_degrees`",
            ),
            (
                r#"{"op": "drag", "handle": [0, 0, 0], "target": [0.1, 0, 0], "protect": {"kind": "box", "min": [-1e40, 0, 0], "max": [0, 0, 0]}}"#,
                "field `min`",
            ),
        ];
        for (json, expected) in cases {
            let msg = parse(json).expect_err(json).to_string();
            assert!(msg.contains(expected), "{json}: {msg}");
        }
        assert!(parse(r#"{"op": "drag", "handle": [0, 0, 0], "target": [1e5, 0, 0]}"#).is_ok());
    }
}
