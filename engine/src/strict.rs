//! Strict JSON reading for the files people write or edit by hand (edit specs, model configs,
//! session manifests): a field or variant the format does not know is an error that names it
//! and the nearest known one ("unknown field `protcet` (did you mean `protect`?)"), never
//! silently ignored. The structs read this way carry `#[serde(deny_unknown_fields)]`; this
//! module turns serde's message into one that says what to type instead.

use serde::de::DeserializeOwned;

/// " (did you mean `k`?)" for the known name `k` nearest `given` (edit distance), or "" when
/// `known` is empty or `given` is nothing like any of them.
pub fn did_you_mean(given: &str, known: &[&str]) -> String {
    known
        .iter()
        .map(|k| (strsim::levenshtein(given, k), *k))
        .min()
        .filter(|&(d, k)| d <= given.len().max(k.len()) / 2 + 1)
        .map_or(String::new(), |(_, k)| format!(" (did you mean `{k}`?)"))
}

/// serde_json's message for `e`, with the nearest known name added to an unknown field's or
/// variant's ("unknown field `x`, expected one of `a`, `b` (did you mean `a`?) at line 1
/// column 5").
pub fn explain(e: &serde_json::Error) -> String {
    let message = e.to_string();
    for what in ["unknown field `", "unknown variant `"] {
        let Some(start) = message.find(what) else {
            continue;
        };
        let rest = &message[start + what.len()..];
        let Some(end) = rest.find('`') else {
            continue;
        };
        let given = &rest[..end];
        let after = &rest[end + 1..];
        // "expected one of `a`, `b`" or "expected `a`", up to " at line" (serde_json's suffix).
        let list_end = after.find(" at line").unwrap_or(after.len());
        let known: Vec<&str> = after[..list_end].split('`').skip(1).step_by(2).collect();
        let hint = did_you_mean(given, &known);
        let (head, tail) = message.split_at(start + what.len() + end + 1 + list_end);
        return format!("{head}{hint}{tail}");
    }
    message
}

/// Parses JSON bytes into `T`, with [`explain`]'s message on failure.
pub fn from_slice<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    serde_json::from_slice(bytes).map_err(|e| explain(&e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Config {
        resolution: usize,
        truncation: f32,
        #[serde(default)]
        mode: Mode,
    }

    #[derive(Debug, Default, Deserialize)]
    #[serde(rename_all = "snake_case")]
    enum Mode {
        #[default]
        Periodic,
        Symmetric,
    }

    #[test]
    fn unknown_fields_name_the_nearest_known_one() {
        let e = from_slice::<Config>(br#"{"resolution": 64, "truncaton": 0.1}"#).unwrap_err();
        assert!(e.contains("unknown field `truncaton`"), "{e}");
        assert!(e.contains("(did you mean `truncation`?)"), "{e}");
        assert!(e.contains("at line 1"), "{e}");
    }

    #[test]
    fn unknown_variants_name_the_nearest_known_one() {
        let text = br#"{"resolution": 64, "truncation": 0.1, "mode": "symetric"}"#;
        let e = from_slice::<Config>(text).unwrap_err();
        assert!(e.contains("unknown variant `symetric`"), "{e}");
        assert!(e.contains("(did you mean `symmetric`?)"), "{e}");
    }

    #[test]
    fn nothing_alike_gets_no_guess() {
        assert_eq!(did_you_mean("zzzzzzzzzz", &["resolution", "mode"]), "");
        assert_eq!(did_you_mean("x", &[]), "");
        assert_eq!(
            did_you_mean("protcet", &["protect"]),
            " (did you mean `protect`?)"
        );
    }

    #[test]
    fn other_errors_are_serdes_own() {
        let e = from_slice::<Config>(br#"{"resolution": -1, "truncation": 0.1}"#).unwrap_err();
        assert!(e.contains("invalid value"), "{e}");
        assert!(from_slice::<Config>(br#"{"resolution": 64, "truncation": 0.5}"#).is_ok());
    }
}
