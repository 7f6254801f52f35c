//! The on-disk form of an editor session (a folder `NAME.cnssession/`): the manifest
//! `session.json` and the raw TSDF files beside it. The app turns it into its document; this
//! module only reads, checks and writes the files, so every reader of them (the editor, its
//! crash recovery, the fuzz targets) checks the same things.
//!
//! Layout: `session.json` (format, version, entries with their labels and file names, the
//! present index, source path, frame) beside `NNN.tsdf` (an exact TSDF: `n^3` little-endian
//! f32, x-major like [`Volume::data`]), and for an encoded entry `NNN.cnslatent` (the latent)
//! and `NNN.model.tsdf` (what it decodes to). The manifest is strict: unknown fields are
//! refused with the nearest known one, file names must be plain names inside the folder, grid
//! sizes are bounded and the present index must name an entry.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::geometry::{CanonicalFrame, Volume, atomic::write_atomic};
use crate::{Error, Result};

/// The folder extension of a session.
pub const SESSION_EXTENSION: &str = "cnssession";
/// The manifest's file name inside the folder.
pub const MANIFEST_FILE: &str = "session.json";
const FORMAT: &str = "cns-edit session";
const VERSION: u32 = 1;
/// The largest TSDF grid a session may hold (the editor works at 128^3; 1024^3 is 4 GiB).
pub const MAX_GRID: usize = 1024;
/// The most history entries a session may hold.
pub const MAX_ENTRIES: usize = 10_000;

/// A session's manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always "cns-edit session".
    pub format: String,
    /// The format version (1).
    pub version: u32,
    /// The present entry's index.
    pub current: usize,
    /// The file the document was opened from.
    pub source: Option<PathBuf>,
    /// The canonical frame of the document (where its meshes are written back).
    pub frame: CanonicalFrame,
    /// The history, oldest first.
    pub entries: Vec<ManifestEntry>,
}

/// One history entry of a [`Manifest`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestEntry {
    /// The entry's label in the history ("Delete", "Drag", ...).
    pub label: String,
    /// The grid size of its exact TSDF.
    pub n: usize,
    /// The file of its exact TSDF.
    pub tsdf: String,
    /// The file of its latent, when encoded.
    pub latent: Option<String>,
    /// The grid size of the model's decode, when encoded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_n: Option<usize>,
    /// The file of the model's decode, when encoded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_tsdf: Option<String>,
}

impl Manifest {
    /// A manifest of `entries` at `current`.
    pub fn new(
        current: usize,
        source: Option<PathBuf>,
        frame: CanonicalFrame,
        entries: Vec<ManifestEntry>,
    ) -> Self {
        Self {
            format: FORMAT.into(),
            version: VERSION,
            current,
            source,
            frame,
            entries,
        }
    }

    /// Writes the manifest into the session folder `dir` (atomically).
    pub fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MANIFEST_FILE);
        let json = serde_json::to_vec_pretty(self)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        write_atomic(&path, true, |w| w.write_all(&json))
    }

    /// Reads and checks the manifest of the session folder `dir`.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        Self::parse(&path, &bytes)
    }

    /// Parses and checks a manifest's bytes (`path` names it in errors).
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self> {
        let manifest: Self = crate::strict::from_slice(bytes)
            .map_err(|e| Error::import(path, format!("not a session manifest: {e}")))?;
        manifest.check().map_err(|e| Error::import(path, e))?;
        Ok(manifest)
    }

    /// The checks [`Self::parse`] makes, as a message naming the field.
    fn check(&self) -> std::result::Result<(), String> {
        if self.format != FORMAT || self.version != VERSION {
            return Err(format!(
                "format {:?} version {} is not {FORMAT:?} version {VERSION}",
                self.format, self.version
            ));
        }
        let f = &self.frame;
        if !(f.center.is_finite() && f.scale.is_finite() && f.scale > 0.0) {
            return Err(format!(
                "field `frame`: centre {:?} and scale {} must be finite, the scale positive",
                f.center, f.scale
            ));
        }
        if self.entries.is_empty() {
            return Err("field `entries`: the session has no entries".into());
        }
        if self.entries.len() > MAX_ENTRIES {
            return Err(format!(
                "field `entries`: {} entries, at most {MAX_ENTRIES}",
                self.entries.len()
            ));
        }
        if self.current >= self.entries.len() {
            return Err(format!(
                "field `current`: {} but there are {} entries",
                self.current,
                self.entries.len()
            ));
        }
        for (i, entry) in self.entries.iter().enumerate() {
            let at = |field: &str| format!("entry {i}: field `{field}`");
            check_grid(entry.n).map_err(|e| format!("{}: {e}", at("n")))?;
            check_name(&entry.tsdf).map_err(|e| format!("{}: {e}", at("tsdf")))?;
            if let Some(name) = &entry.latent {
                check_name(name).map_err(|e| format!("{}: {e}", at("latent")))?;
            }
            match (&entry.model_tsdf, entry.model_n) {
                (Some(name), Some(n)) => {
                    check_name(name).map_err(|e| format!("{}: {e}", at("model_tsdf")))?;
                    check_grid(n).map_err(|e| format!("{}: {e}", at("model_n")))?;
                }
                (None, None) => {}
                _ => {
                    return Err(format!(
                        "entry {i}: fields `model_tsdf` and `model_n` go together"
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A grid size a session may hold.
fn check_grid(n: usize) -> std::result::Result<(), String> {
    if n == 0 || n > MAX_GRID {
        return Err(format!("{n} is not a grid size (1 to {MAX_GRID})"));
    }
    Ok(())
}

/// A file name inside the session folder: one plain component, no separators, no `..`.
fn check_name(name: &str) -> std::result::Result<(), String> {
    let mut parts = Path::new(name).components();
    match (parts.next(), parts.next()) {
        (Some(std::path::Component::Normal(part)), None) if part == name => Ok(()),
        _ => Err(format!(
            "{name:?} is not a file name inside the session folder"
        )),
    }
}

/// Writes a TSDF as raw little-endian f32 (atomically).
pub fn write_tsdf(path: &Path, volume: &Volume) -> Result<()> {
    write_atomic(path, true, |w| {
        for v in &volume.data {
            w.write_all(&v.to_le_bytes())?;
        }
        Ok(())
    })
}

/// Reads an `n^3` TSDF written by [`write_tsdf`]; its size must match and its values be
/// finite.
pub fn read_tsdf(path: &Path, n: usize) -> Result<Volume> {
    check_grid(n).map_err(|e| Error::import(path, e))?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let cells = n * n * n;
    if bytes.len() != 4 * cells {
        return Err(Error::import(
            path,
            format!(
                "{} bytes, a {n}^3 TSDF has {} (the file is damaged)",
                bytes.len(),
                4 * cells
            ),
        ));
    }
    let data: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(Error::import(
            path,
            format!("value {i} is {} (the file is damaged)", data[i]),
        ));
    }
    Ok(Volume { n, data })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn manifest() -> Manifest {
        let frame = CanonicalFrame::from_bounds(Vec3::ZERO, Vec3::ONE).expect("frame");
        Manifest::new(
            0,
            None,
            frame,
            vec![ManifestEntry {
                label: "Open".into(),
                n: 16,
                tsdf: "000.tsdf".into(),
                latent: None,
                model_n: None,
                model_tsdf: None,
            }],
        )
    }

    fn parse(m: &Manifest) -> Result<Manifest> {
        Manifest::parse(
            Path::new("s/session.json"),
            &serde_json::to_vec(m).expect("json"),
        )
    }

    #[test]
    fn round_trips() {
        let m = manifest();
        assert_eq!(parse(&m).expect("parses"), m);
        let dir = tempfile::tempdir().expect("temp dir");
        m.save(dir.path()).expect("saves");
        assert_eq!(Manifest::load(dir.path()).expect("loads"), m);
    }

    #[test]
    fn unknown_fields_are_named() {
        let mut value = serde_json::to_value(manifest()).expect("json");
        value["curent"] = 0.into();
        let e = Manifest::parse(Path::new("s/session.json"), value.to_string().as_bytes())
            .expect_err("refused");
        let text = e.to_string();
        assert!(text.starts_with("s/session.json: "), "{text}");
        assert!(text.contains("unknown field `curent`"), "{text}");
        assert!(text.contains("did you mean `current`?"), "{text}");
    }

    #[test]
    fn names_outside_the_folder_are_refused() {
        for bad in ["../x.tsdf", "/etc/passwd", "a/b.tsdf", "", ".", ".."] {
            let mut m = manifest();
            m.entries[0].tsdf = bad.into();
            let e = parse(&m).expect_err(bad).to_string();
            assert!(e.contains("entry 0: field `tsdf`"), "{bad}: {e}");
        }
        let mut m = manifest();
        m.entries[0].latent = Some("../../l.cnslatent".into());
        assert!(
            parse(&m)
                .expect_err("latent")
                .to_string()
                .contains("`latent`")
        );
    }

    #[test]
    fn sizes_and_indices_are_checked() {
        let mut m = manifest();
        m.entries[0].n = 4_194_304; // n^3 wraps to 0 in 64 bits
        assert!(parse(&m).expect_err("n").to_string().contains("field `n`"));
        let mut m = manifest();
        m.current = 1;
        assert!(
            parse(&m)
                .expect_err("current")
                .to_string()
                .contains("`current`")
        );
        let mut m = manifest();
        m.entries.clear();
        assert!(
            parse(&m)
                .expect_err("empty")
                .to_string()
                .contains("no entries")
        );
        let mut m = manifest();
        m.entries[0].model_n = Some(16);
        assert!(
            parse(&m)
                .expect_err("pair")
                .to_string()
                .contains("go together")
        );
        let mut m = manifest();
        m.frame.scale = 0.0;
        assert!(
            parse(&m)
                .expect_err("frame")
                .to_string()
                .contains("`frame`")
        );
    }

    #[test]
    fn tsdf_files_are_checked() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("000.tsdf");
        let volume = Volume::filled(4, 0.25);
        write_tsdf(&path, &volume).expect("writes");
        assert_eq!(read_tsdf(&path, 4).expect("reads"), volume);
        assert!(read_tsdf(&path, 5).is_err(), "wrong size");
        assert!(read_tsdf(&path, 0).is_err(), "no grid");
        let mut bytes = std::fs::read(&path).expect("reads");
        bytes[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        std::fs::write(&path, bytes).expect("writes");
        let e = read_tsdf(&path, 4).expect_err("NaN").to_string();
        assert!(e.contains("value 0 is NaN"), "{e}");
    }
}
