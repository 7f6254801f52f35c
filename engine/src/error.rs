//! The engine's error type: every failure names the file or input it concerns.

use std::path::PathBuf;

/// Result alias used throughout the engine.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in the engine.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading or writing a file failed at the OS level.
    ///
    /// The OS error is part of the message and deliberately not the error's `source()`, so a
    /// printed chain (`{:#}`) says it once.
    #[error("{path}: {error}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying OS error.
        error: std::io::Error,
    },
    /// A file could be read but its contents are not a usable shape.
    #[error("{path}: {reason}")]
    Import {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong with it, in words.
        reason: String,
    },
    /// The file's extension is not one of the supported formats.
    #[error("{path}: unknown file format (supported: {supported})")]
    UnknownFormat {
        /// The file concerned.
        path: PathBuf,
        /// The supported extensions, comma separated.
        supported: &'static str,
    },
    /// Refusing to overwrite an existing file.
    #[error("{path}: file exists (use --force to overwrite)")]
    Exists {
        /// The file that already exists.
        path: PathBuf,
    },
    /// An argument or input value is out of its valid range.
    #[error("invalid input: {0}")]
    Invalid(String),
    /// A tensor computation of the model failed: a numerical or internal failure of the
    /// networks (candle's error, with what the engine was doing), not bad input.
    /// candle's error is in the message, not the `source()` (said once, as for [`Error::Io`]).
    #[error("{context}: the model's computation failed: {error}")]
    Model {
        /// What the engine was doing.
        context: String,
        /// candle's error.
        error: Box<candle_core::Error>,
    },
    /// The work was cancelled before it finished.
    #[error("cancelled")]
    Cancelled,
}

impl Error {
    /// Shorthand for an [`Error::Import`] about `path`.
    pub fn import(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Import {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// candle's error `e` met while doing `context`, as an [`Error::Model`].
    pub fn from_candle(context: impl Into<String>, e: candle_core::Error) -> Self {
        Self::Model {
            context: context.into(),
            error: Box::new(e),
        }
    }

    /// Shorthand for an [`Error::Io`] about `path`.
    pub fn io(path: impl Into<PathBuf>, error: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            error,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candle_errors_are_model_failures_with_their_context() {
        let shape = candle_core::Error::Msg("shape mismatch in matmul".into());
        let e = Error::from_candle("decoding", shape);
        assert!(matches!(e, Error::Model { .. }), "{e:?}");
        let text = e.to_string();
        assert_eq!(
            text,
            "decoding: the model's computation failed: shape mismatch in matmul"
        );
        assert!(std::error::Error::source(&e).is_none(), "said once");
    }

    /// The whole chain a CLI prints (`{:#}`: each error and its sources) names the OS error
    /// once ("Is a directory (os error 21): Is a directory (os error 21)" before).
    #[test]
    fn os_errors_are_said_once() {
        let dir = tempfile::tempdir().expect("temp dir");
        let io = std::fs::read(dir.path()).expect_err("reading a directory fails");
        let os = io.to_string();
        let e = Error::io(dir.path(), io);
        let mut chain = e.to_string();
        let mut source = std::error::Error::source(&e);
        while let Some(s) = source {
            chain.push_str(&format!(": {s}"));
            source = s.source();
        }
        assert_eq!(chain.matches(&os).count(), 1, "{chain}");
        assert!(
            chain.starts_with(&dir.path().display().to_string()),
            "{chain}"
        );
    }
}
