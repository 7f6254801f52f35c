//! The editor settings that survive a restart: the tool, the brush radius, the Result setting,
//! the ground grid, the folder of the last file, and the recently opened files. eframe stores
//! them (its `persistence` feature: a RON file in the platform's data folder, beside the window
//! size and panel layout it keeps itself) under [`KEY`]; a missing, old or hand-edited entry
//! falls back field by field to the defaults ([`Settings::sanitized`]), so a bad value never
//! stops the editor from starting.

use std::path::{Path, PathBuf};

use cns_edit_engine::edit::composite::CompositeMode;
use serde::{Deserialize, Serialize};

use crate::tools::Tool;

/// The key of the settings in eframe's storage.
pub const KEY: &str = "cns-edit/settings";

/// Recent files kept (File > Open Recent).
pub const MAX_RECENT: usize = 10;

/// The range of the brush radius (canonical units), as the tools panel's slider allows.
pub const BRUSH_RADIUS: std::ops::RangeInclusive<f32> = 0.01..=0.4;

/// What the editor remembers between runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// The active tool.
    pub tool: Tool,
    /// The brush radius (canonical units).
    pub brush_radius: f32,
    /// What an edit's result is made of.
    pub edit_mode: CompositeMode,
    /// The viewport's ground grid.
    pub show_grid: bool,
    /// The folder of the last file opened or saved (where the dialogs start).
    pub last_folder: Option<PathBuf>,
    /// Recently opened files, newest first.
    pub recent: Vec<PathBuf>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            tool: Tool::Brush,
            brush_radius: 0.08,
            edit_mode: CompositeMode::default(),
            show_grid: true,
            last_folder: None,
            recent: Vec::new(),
        }
    }
}

impl Settings {
    /// Puts `path` first among the recent files (once; at most [`MAX_RECENT`]) and its folder
    /// as the last folder. Relative paths are made absolute against the working directory, so
    /// the entry still works after the editor starts elsewhere.
    pub fn remember(&mut self, path: &Path) {
        let path = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        self.recent.retain(|p| p != &path);
        self.recent.insert(0, path.clone());
        self.recent.truncate(MAX_RECENT);
        self.remember_folder(&path);
    }

    /// Sets the last folder to `path`'s folder.
    pub fn remember_folder(&mut self, path: &Path) {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            self.last_folder = Some(parent.to_path_buf());
        }
    }

    /// These settings with every out-of-range value replaced by its default: a brush radius
    /// outside the slider's range (or not a number), more than [`MAX_RECENT`] or repeated
    /// recent files.
    pub fn sanitized(mut self) -> Self {
        let defaults = Self::default();
        if !BRUSH_RADIUS.contains(&self.brush_radius) {
            self.brush_radius = defaults.brush_radius;
        }
        let mut seen = Vec::new();
        self.recent.retain(|p| {
            let new = !seen.contains(p);
            seen.push(p.clone());
            new
        });
        self.recent.truncate(MAX_RECENT);
        self
    }

    /// The settings stored in `storage`, sanitized; the defaults when there are none or they
    /// do not parse.
    pub fn load(storage: Option<&dyn eframe::Storage>) -> Self {
        storage
            .and_then(|s| eframe::get_value::<Self>(s, KEY))
            .unwrap_or_default()
            .sanitized()
    }

    /// Writes these settings to `storage` (eframe flushes it).
    pub fn store(&self, storage: &mut dyn eframe::Storage) {
        eframe::set_value(storage, KEY, self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eframe::Storage;
    use std::collections::HashMap;

    #[derive(Default)]
    struct Memory(HashMap<String, String>);

    impl eframe::Storage for Memory {
        fn get_string(&self, key: &str) -> Option<String> {
            self.0.get(key).cloned()
        }
        fn set_string(&mut self, key: &str, value: String) {
            self.0.insert(key.to_owned(), value);
        }
        fn remove_string(&mut self, key: &str) {
            self.0.remove(key);
        }
        fn flush(&mut self) {}
    }

    #[test]
    fn settings_round_trip_and_bad_values_fall_back() {
        let mut s = Settings {
            tool: Tool::Drag,
            brush_radius: 0.2,
            edit_mode: CompositeMode::Geometry,
            show_grid: false,
            ..Settings::default()
        };
        for i in 0..12 {
            s.remember(Path::new(&format!("/shapes/s{i}.obj")));
        }
        s.remember(Path::new("/shapes/s3.obj"));
        assert_eq!(s.recent.len(), MAX_RECENT);
        assert_eq!(
            s.recent[0],
            Path::new("/shapes/s3.obj"),
            "newest first, once"
        );
        assert_eq!(s.recent.iter().filter(|p| p.ends_with("s3.obj")).count(), 1);
        assert_eq!(s.last_folder.as_deref(), Some(Path::new("/shapes")));
        let mut storage = Memory::default();
        s.store(&mut storage);
        assert_eq!(Settings::load(Some(&storage)), s);
        // Nothing stored, garbage, and a hand-edited radius with an unknown field.
        assert_eq!(Settings::load(None), Settings::default());
        storage.set_string(KEY, "not ron (".into());
        assert_eq!(Settings::load(Some(&storage)), Settings::default());
        storage.set_string(KEY, "(brush_radius: 7.0, tool: Drag)".into());
        let loaded = Settings::load(Some(&storage));
        assert_eq!(loaded.tool, Tool::Drag);
        assert_eq!(loaded.brush_radius, Settings::default().brush_radius);
        // A relative path is stored absolute.
        let mut r = Settings::default();
        r.remember(Path::new("rel/x.ply"));
        assert!(r.recent[0].is_absolute() && r.recent[0].ends_with("rel/x.ply"));
    }
}
