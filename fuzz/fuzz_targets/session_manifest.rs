//! Fuzzes the `.cnssession` manifest reader: an accepted manifest names an entry as the
//! present one and only files inside its folder.
#![no_main]

use cns_edit_engine::edit::session_file::Manifest;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.cnssession/session.json");
    if let Ok(manifest) = Manifest::parse(path, data) {
        assert!(manifest.current < manifest.entries.len());
        for entry in &manifest.entries {
            assert!(!entry.tsdf.contains('/') && entry.tsdf != "..");
        }
    }
});
