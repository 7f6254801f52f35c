//! The WGSL sources, embedded at build time, and the `#include "path"` expansion that joins
//! an entry shader with its pieces from `shaders/lib/`.
//!
//! A line `#include "name.wgsl"` (alone on its line) is replaced by that file, resolved
//! relative to the including file's folder. Every file is included at most once (later
//! includes of the same file are dropped), so pieces may include what they use without
//! duplicate definitions. The expansion marks each file's start and end with a comment.

use std::collections::HashSet;
use std::fmt;

/// Every WGSL file of `shaders/`, by path relative to that folder.
const SOURCES: &[(&str, &str)] = &[
    (
        "raymarch.wgsl",
        include_str!("../../../shaders/raymarch.wgsl"),
    ),
    ("blit.wgsl", include_str!("../../../shaders/blit.wgsl")),
    ("mesh.wgsl", include_str!("../../../shaders/mesh.wgsl")),
    (
        "lib/fullscreen.wgsl",
        include_str!("../../../shaders/lib/fullscreen.wgsl"),
    ),
    (
        "lib/camera.wgsl",
        include_str!("../../../shaders/lib/camera.wgsl"),
    ),
    (
        "lib/sdf.wgsl",
        include_str!("../../../shaders/lib/sdf.wgsl"),
    ),
    (
        "lib/overlay.wgsl",
        include_str!("../../../shaders/lib/overlay.wgsl"),
    ),
    (
        "lib/shading.wgsl",
        include_str!("../../../shaders/lib/shading.wgsl"),
    ),
];

/// The raymarching viewport's entry shader.
pub const RAYMARCH: &str = "raymarch.wgsl";
/// The upscaling blit's entry shader.
pub const BLIT: &str = "blit.wgsl";
/// The preview mesh's entry shader.
pub const MESH: &str = "mesh.wgsl";

/// Why a shader could not be assembled.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ShaderSourceError {
    /// An included (or the entry) file does not exist.
    NotFound {
        /// The missing file, relative to `shaders/`.
        path: String,
        /// The file that included it (`None` for the entry).
        included_from: Option<String>,
    },
    /// A line starting with `#include` that is not `#include "path"`.
    BadDirective {
        /// The file holding the line.
        file: String,
        /// 1-based line number.
        line: usize,
    },
}

impl fmt::Display for ShaderSourceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotFound {
                path,
                included_from: Some(from),
            } => write!(f, "shader {path} (included from {from}) not found"),
            Self::NotFound {
                path,
                included_from: None,
            } => write!(f, "shader {path} not found"),
            Self::BadDirective { file, line } => {
                write!(f, "{file}:{line}: expected #include \"path\"")
            }
        }
    }
}

impl std::error::Error for ShaderSourceError {}

/// The embedded text of `path` (relative to `shaders/`), if it is one of the app's shaders.
pub fn embedded(path: &str) -> Option<&'static str> {
    SOURCES.iter().find(|(p, _)| *p == path).map(|(_, s)| *s)
}

/// Paths of all embedded shader files.
pub fn embedded_paths() -> impl Iterator<Item = &'static str> {
    SOURCES.iter().map(|(p, _)| *p)
}

/// `entry` with its includes expanded from the embedded sources.
pub fn expand_embedded(entry: &str) -> Result<String, ShaderSourceError> {
    expand(entry, |path| embedded(path).map(str::to_owned))
}

/// The raymarch shader, ready for `create_shader_module`.
pub fn raymarch_wgsl() -> Result<String, ShaderSourceError> {
    expand_embedded(RAYMARCH)
}

/// The blit shader, ready for `create_shader_module`.
pub fn blit_wgsl() -> Result<String, ShaderSourceError> {
    expand_embedded(BLIT)
}

/// The preview-mesh shader, ready for `create_shader_module`.
pub fn mesh_wgsl() -> Result<String, ShaderSourceError> {
    expand_embedded(MESH)
}

/// `entry` with its includes expanded, reading files through `load` (path relative to the
/// shader root, `/`-separated, normalised).
pub fn expand(
    entry: &str,
    mut load: impl FnMut(&str) -> Option<String>,
) -> Result<String, ShaderSourceError> {
    let mut out = String::new();
    let mut seen = HashSet::new();
    let entry = normalize(entry);
    let text = load(&entry).ok_or_else(|| ShaderSourceError::NotFound {
        path: entry.clone(),
        included_from: None,
    })?;
    seen.insert(entry.clone());
    expand_into(&entry, &text, &mut load, &mut seen, &mut out)?;
    Ok(out)
}

/// The paths `entry` includes, directly or not, itself first.
pub fn included_files(
    entry: &str,
    load: impl FnMut(&str) -> Option<String>,
) -> Result<Vec<String>, ShaderSourceError> {
    let text = expand(entry, load)?;
    Ok(text
        .lines()
        .filter_map(|l| l.strip_prefix("// --- begin "))
        .filter_map(|l| l.strip_suffix(" ---"))
        .map(str::to_owned)
        .collect())
}

fn expand_into(
    file: &str,
    text: &str,
    load: &mut impl FnMut(&str) -> Option<String>,
    seen: &mut HashSet<String>,
    out: &mut String,
) -> Result<(), ShaderSourceError> {
    out.push_str(&format!("// --- begin {file} ---\n"));
    for (number, line) in text.lines().enumerate() {
        let trimmed = line.trim();
        let Some(rest) = trimmed.strip_prefix("#include") else {
            out.push_str(line);
            out.push('\n');
            continue;
        };
        let name = rest
            .trim()
            .strip_prefix('"')
            .and_then(|r| r.strip_suffix('"'))
            .filter(|n| !n.is_empty())
            .ok_or_else(|| ShaderSourceError::BadDirective {
                file: file.to_owned(),
                line: number + 1,
            })?;
        let dir = file.rsplit_once('/').map_or("", |(d, _)| d);
        let path = normalize(&if dir.is_empty() {
            name.to_owned()
        } else {
            format!("{dir}/{name}")
        });
        if !seen.insert(path.clone()) {
            continue;
        }
        let included = load(&path).ok_or_else(|| ShaderSourceError::NotFound {
            path: path.clone(),
            included_from: Some(file.to_owned()),
        })?;
        expand_into(&path, &included, load, seen, out)?;
    }
    out.push_str(&format!("// --- end {file} ---\n"));
    Ok(())
}

/// Resolves `.` and `..` components of a `/`-separated relative path.
fn normalize(path: &str) -> String {
    let mut parts: Vec<&str> = Vec::new();
    for part in path.split('/') {
        match part {
            "" | "." => {}
            ".." => {
                parts.pop();
            }
            p => parts.push(p),
        }
    }
    parts.join("/")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn files(list: &[(&str, &str)]) -> HashMap<String, String> {
        list.iter()
            .map(|(p, s)| ((*p).to_owned(), (*s).to_owned()))
            .collect()
    }

    #[test]
    fn includes_resolve_relative_and_once() {
        let fs = files(&[
            (
                "main.wgsl",
                "#include \"lib/a.wgsl\"\n#include \"lib/b.wgsl\"\nfn main() {}",
            ),
            ("lib/a.wgsl", "#include \"b.wgsl\"\nfn a() {}"),
            ("lib/b.wgsl", "  #include \"../lib/a.wgsl\"\nfn b() {}"),
        ]);
        let out = expand("main.wgsl", |p| fs.get(p).cloned()).expect("expands");
        assert_eq!(out.matches("fn a()").count(), 1);
        assert_eq!(out.matches("fn b()").count(), 1);
        assert!(out.find("fn b()") < out.find("fn a()"));
        let listed = included_files("main.wgsl", |p| fs.get(p).cloned()).expect("expands");
        assert_eq!(listed, ["main.wgsl", "lib/a.wgsl", "lib/b.wgsl"]);
    }

    #[test]
    fn errors_name_the_file() {
        let fs = files(&[
            ("main.wgsl", "#include \"nope.wgsl\""),
            ("bad.wgsl", "#include nope"),
        ]);
        let err = expand("main.wgsl", |p| fs.get(p).cloned()).expect_err("missing include");
        assert_eq!(
            err.to_string(),
            "shader nope.wgsl (included from main.wgsl) not found"
        );
        let err = expand("bad.wgsl", |p| fs.get(p).cloned()).expect_err("bad directive");
        assert_eq!(err.to_string(), "bad.wgsl:1: expected #include \"path\"");
    }

    #[test]
    fn the_embedded_raymarch_shader_expands() {
        let src = raymarch_wgsl().expect("expands");
        assert!(!src.contains("#include"));
        assert!(src.contains("fn fs_main"));
        assert!(src.contains("struct ViewUniforms"));
    }
}
