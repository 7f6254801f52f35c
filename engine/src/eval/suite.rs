//! Edit benchmark suites: the JSON files `cns-edit eval --suite` reads.
//!
//! A suite is `{"format_version": 1, "category": "bench", "cases": [CASE, ..]}`; a case is
//! `{"id": SHAPE_ID, "name": TEXT, "operations": [OP, ..], "protect": REGION?,
//! "symmetric": BOOL?}` with the operations and protected region written exactly as in an
//! edit spec ([`crate::edit::spec`]), coordinates in the canonical frame. Cases name shapes of
//! the dataset by id (the validation split's, so the model never trained on them) and hold no
//! shape data. `symmetric: true` marks a mirror-symmetric shape (in x) under an edit that
//! keeps the symmetry, so its symmetry error is reported.
//!
//! Errors name the case (position, name) and the field.

use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::edit::spec;
use crate::ops::{Operation, Region};
use crate::{Error, Result};

/// The suite format this build reads.
pub const SUITE_FORMAT_VERSION: u32 = 1;

/// One edit case of a suite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalCase {
    /// Id of the dataset shape the edit starts from.
    pub id: String,
    /// What a user would call the edit ("delete the backrest").
    pub name: String,
    /// The operations, applied together (as in an edit spec).
    pub operations: Vec<Operation>,
    /// A region whose features are held at their start values (ours only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protect: Option<Region>,
    /// The input is mirror-symmetric in x and the edit keeps that: report the symmetry error.
    #[serde(default)]
    pub symmetric: bool,
}

impl EvalCase {
    /// The operator the case is grouped under: the operations' common name, or `mixed`.
    pub fn operator(&self) -> &'static str {
        match self.operations.first() {
            Some(first) if self.operations.iter().all(|op| op.name() == first.name()) => {
                first.name()
            }
            _ => "mixed",
        }
    }
}

/// A parsed suite.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Suite {
    /// Format version ([`SUITE_FORMAT_VERSION`]).
    pub format_version: u32,
    /// The shape category the ids belong to (`bench`, `chair`).
    pub category: String,
    /// The cases, in run order.
    pub cases: Vec<EvalCase>,
}

fn invalid(msg: String) -> Error {
    Error::Invalid(msg)
}

fn parse_case(value: Value, index: usize) -> Result<EvalCase> {
    let at = format!("case {index}");
    let Value::Object(mut map) = value else {
        return Err(invalid(format!("{at}: expected an object")));
    };
    let text_field = |map: &serde_json::Map<String, Value>, name: &str| match map.get(name) {
        Some(Value::String(s)) if !s.trim().is_empty() => Ok(s.clone()),
        Some(Value::String(_)) => Err(invalid(format!("{at}: field `{name}` is empty"))),
        Some(other) => Err(invalid(format!(
            "{at}: field `{name}` must be a string, got {other}"
        ))),
        None => Err(invalid(format!("{at}: missing field `{name}`"))),
    };
    let id = text_field(&map, "id")?;
    let name = text_field(&map, "name")?;
    let at = format!("{at} ({name:?})");
    let symmetric = match map.remove("symmetric") {
        None | Some(Value::Null) => false,
        Some(Value::Bool(b)) => b,
        Some(other) => {
            return Err(invalid(format!(
                "{at}: field `symmetric` must be true or false, got {other}"
            )));
        }
    };
    let Some(operations) = map.remove("operations") else {
        return Err(invalid(format!("{at}: missing field `operations`")));
    };
    let mut spec_value = serde_json::Map::new();
    spec_value.insert("operations".into(), operations);
    if let Some(protect) = map.remove("protect") {
        spec_value.insert("protect".into(), protect);
    }
    for key in map.keys() {
        if !["id", "name"].contains(&key.as_str()) {
            return Err(invalid(format!(
                "{at}: unknown field `{key}` (expected id, name, operations, protect, symmetric)"
            )));
        }
    }
    let parsed = spec::parse(&Value::Object(spec_value).to_string())
        .map_err(|e| invalid(format!("{at}: {e}")))?;
    Ok(EvalCase {
        id,
        name,
        operations: parsed.operations,
        protect: parsed.protect,
        symmetric,
    })
}

/// Parses a suite's JSON text.
pub fn parse(text: &str) -> Result<Suite> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| invalid(format!("suite is not JSON: {e}")))?;
    let Value::Object(mut map) = value else {
        return Err(invalid(
            "suite: expected an object {\"format_version\", \"category\", \"cases\"}".into(),
        ));
    };
    let version = match map.remove("format_version") {
        Some(Value::Number(n)) => n.as_u64().unwrap_or(0),
        None => return Err(invalid("suite: missing field `format_version`".into())),
        Some(other) => {
            return Err(invalid(format!(
                "suite: field `format_version` must be a number, got {other}"
            )));
        }
    };
    if version != u64::from(SUITE_FORMAT_VERSION) {
        return Err(invalid(format!(
            "suite: format version {version} (this build reads {SUITE_FORMAT_VERSION})"
        )));
    }
    let category = match map.remove("category") {
        Some(Value::String(s)) => s,
        None => return Err(invalid("suite: missing field `category`".into())),
        Some(other) => {
            return Err(invalid(format!(
                "suite: field `category` must be a string, got {other}"
            )));
        }
    };
    let cases = match map.remove("cases") {
        Some(Value::Array(items)) if !items.is_empty() => items,
        Some(Value::Array(_)) => return Err(invalid("suite: field `cases` is empty".into())),
        _ => {
            return Err(invalid(
                "suite: field `cases` must be a list of cases".into(),
            ));
        }
    };
    let cases = cases
        .into_iter()
        .enumerate()
        .map(|(i, v)| parse_case(v, i + 1))
        .collect::<Result<Vec<_>>>()?;
    Ok(Suite {
        format_version: SUITE_FORMAT_VERSION,
        category,
        cases,
    })
}

/// Reads and parses a suite file (errors name the file).
pub fn load(path: &Path) -> Result<Suite> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text).map_err(|e| Error::import(path, e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE: &str = r#"{"format_version": 1, "category": "bench", "cases": [
        {"id": "abc", "name": "delete the backrest", "symmetric": true,
         "operations": [{"op": "delete", "region": {"kind": "box", "min": [0, 0, 0], "max": [0.3, 0.3, 0.3]}}]},
        {"id": "abc", "name": "drag", "operations": [{"op": "drag", "handle": [0, 0, 0], "target": [0, 0.2, 0]}],
         "protect": {"kind": "box", "min": [-1, -1, -1], "max": [0, 0, 0]}}]}"#;

    #[test]
    fn parses_cases_with_their_options() {
        let suite = parse(ONE).expect("parses");
        assert_eq!(suite.category, "bench");
        assert_eq!(suite.cases.len(), 2);
        assert!(suite.cases[0].symmetric && !suite.cases[1].symmetric);
        assert_eq!(suite.cases[0].operator(), "delete");
        assert_eq!(suite.cases[1].operator(), "drag");
        assert!(suite.cases[1].protect.is_some() && suite.cases[0].protect.is_none());
    }

    #[test]
    fn errors_name_the_case_and_field() {
        let bad_op = ONE.replace(r#""op": "drag""#, r#""op": "smudge""#);
        let msg = parse(&bad_op).expect_err("unknown op").to_string();
        assert!(
            msg.contains("case 2") && msg.contains("smudge") && msg.contains("field `op`"),
            "{msg}"
        );
        let no_id = ONE.replace(r#""id": "abc", "name": "drag""#, r#""name": "drag""#);
        let msg = parse(&no_id).expect_err("no id").to_string();
        assert!(msg.contains("case 2") && msg.contains("`id`"), "{msg}");
        let typo = ONE.replace(r#""symmetric": true"#, r#""symetric": true"#);
        let msg = parse(&typo).expect_err("typo").to_string();
        assert!(msg.contains("symetric"), "{msg}");
        let version = ONE.replace(r#""format_version": 1"#, r#""format_version": 7"#);
        assert!(
            parse(&version)
                .expect_err("version")
                .to_string()
                .contains('7')
        );
        assert!(parse(r#"{"format_version": 1, "category": "bench", "cases": []}"#).is_err());
    }

    #[test]
    fn the_shipped_suite_loads_and_covers_every_operator() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/eval/bench_suite.json");
        let suite = load(&path).expect("the shipped suite parses");
        assert!(suite.cases.len() >= 40, "{} cases", suite.cases.len());
        for op in ["drag", "delete", "copy", "resize"] {
            let n = suite.cases.iter().filter(|c| c.operator() == op).count();
            assert!(n >= 8, "{op}: {n} cases");
        }
        for op in ["cut_paste", "rotate"] {
            assert!(suite.cases.iter().any(|c| c.operator() == op), "{op}");
        }
        // Every case names a validation-split shape.
        for c in &suite.cases {
            assert!(
                crate::data::split::is_validation(
                    &c.id,
                    crate::data::split::DEFAULT_VALIDATION_FRACTION
                ),
                "{} ({}) is not a validation shape",
                c.id,
                c.name
            );
        }
    }
}
