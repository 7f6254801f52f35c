//! Edit specs: the JSON files `cns-edit edit --spec` reads. A spec is one operation, a list
//! of operations, or `{"operations": [...], "protect": REGION}`; an operation is an object
//! with its operator in `op` (see [`Operation`]), coordinates in the canonical frame.
//!
//! Parsing names what is wrong: the operation's position, the field, and for an unknown
//! operator the ones that exist.

use serde::{Deserialize, Serialize};
use serde_json::Value;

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
}

fn invalid(msg: String) -> Error {
    Error::Invalid(msg)
}

/// Parses one operation from JSON, naming the bad field.
fn parse_operation(value: Value, index: usize) -> Result<Operation> {
    let at = format!("operation {index}");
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
    serde_json::from_value(value).map_err(|e| invalid(format!("{at} ({op}): {e}")))
}

/// Parses a spec's JSON text.
pub fn parse(text: &str) -> Result<EditSpec> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| invalid(format!("edit spec is not JSON: {e}")))?;
    let (list, protect) = match value {
        Value::Array(items) => (items, None),
        Value::Object(mut map) if map.contains_key("operations") => {
            let protect = match map.remove("protect") {
                None | Some(Value::Null) => None,
                Some(p) => Some(
                    serde_json::from_value::<Region>(p)
                        .map_err(|e| invalid(format!("field `protect`: {e}")))?,
                ),
            };
            match map.remove("operations") {
                Some(Value::Array(items)) => (items, protect),
                _ => {
                    return Err(invalid(
                        "field `operations` must be a list of operations".into(),
                    ));
                }
            }
        }
        single @ Value::Object(_) => (vec![single], None),
        other => {
            return Err(invalid(format!(
                "edit spec: expected an operation, a list of them or {{\"operations\": [..]}}, \
                 got {other}"
            )));
        }
    };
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
}
