//! Every entry shader in `shaders/` (after `#include` expansion) parses and validates with
//! naga, without a GPU. New shaders are picked up by listing the folder; lib pieces are
//! checked through the entries that include them.

use std::path::{Path, PathBuf};

use cns_edit_app::viewport::shader_source;
use cns_edit_app::viewport::uniforms::ViewUniforms;
use naga::valid::{Capabilities, ValidationFlags, Validator};

fn shader_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shaders")
}

fn load(path: &str) -> Option<String> {
    std::fs::read_to_string(shader_root().join(path)).ok()
}

fn wgsl_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("shaders folder")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "wgsl"))
        .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn entry_shaders() -> Vec<String> {
    let entries = wgsl_files(&shader_root());
    assert!(
        !entries.is_empty(),
        "no entry shaders in {}",
        shader_root().display()
    );
    entries
}

fn parse(entry: &str) -> naga::Module {
    let source = shader_source::expand(entry, load).unwrap_or_else(|e| panic!("{entry}: {e}"));
    naga::front::wgsl::parse_str(&source)
        .unwrap_or_else(|e| panic!("{entry} does not parse:\n{}", e.emit_to_string(&source)))
}

#[test]
fn every_entry_shader_validates() {
    for entry in entry_shaders() {
        let module = parse(&entry);
        assert!(
            !module.entry_points.is_empty(),
            "{entry} has no entry point"
        );
        let source = shader_source::expand(&entry, load).expect("expands");
        Validator::new(ValidationFlags::all(), Capabilities::all())
            .validate(&module)
            .unwrap_or_else(|e| {
                panic!("{entry} does not validate:\n{}", e.emit_to_string(&source))
            });
        println!("{entry}: ok ({} entry points)", module.entry_points.len());
    }
}

#[test]
fn every_lib_piece_is_used_by_some_entry() {
    let mut used = std::collections::HashSet::new();
    for entry in entry_shaders() {
        used.extend(shader_source::included_files(&entry, load).expect("expands"));
    }
    for piece in wgsl_files(&shader_root().join("lib")) {
        let path = format!("lib/{piece}");
        assert!(
            used.contains(&path),
            "{path} is not included by any entry shader, so no test validates it"
        );
    }
}

#[test]
fn embedded_sources_match_the_files() {
    for path in shader_source::embedded_paths() {
        let on_disk =
            load(path).unwrap_or_else(|| panic!("{path} is embedded but not in shaders/"));
        assert_eq!(
            shader_source::embedded(path),
            Some(on_disk.as_str()),
            "{path}"
        );
    }
    // Everything the app's entry shader includes is embedded.
    for path in shader_source::included_files(shader_source::RAYMARCH, load).expect("expands") {
        assert!(
            shader_source::embedded(&path).is_some(),
            "{path} is not embedded in shader_source.rs"
        );
    }
}

#[test]
fn uniform_block_matches_the_wgsl_layout() {
    let module = parse(shader_source::RAYMARCH);
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    let (handle, _) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some("ViewUniforms"))
        .expect("struct ViewUniforms in the shader");
    let layout = layouter[handle];
    assert_eq!(layout.size as usize, std::mem::size_of::<ViewUniforms>());
    // Rust and WGSL members at the same offsets.
    let naga::TypeInner::Struct { members, .. } = &module.types[handle].inner else {
        panic!("ViewUniforms is not a struct");
    };
    let offsets: Vec<u32> = members.iter().map(|m| m.offset).collect();
    let rust = [
        std::mem::offset_of!(ViewUniforms, world_from_clip),
        std::mem::offset_of!(ViewUniforms, clip_from_world),
        std::mem::offset_of!(ViewUniforms, eye),
        std::mem::offset_of!(ViewUniforms, key_light),
        std::mem::offset_of!(ViewUniforms, fill_light),
        std::mem::offset_of!(ViewUniforms, volume),
        std::mem::offset_of!(ViewUniforms, march),
        std::mem::offset_of!(ViewUniforms, flags),
        std::mem::offset_of!(ViewUniforms, clip_min),
        std::mem::offset_of!(ViewUniforms, clip_max),
    ];
    assert_eq!(offsets, rust.map(|o| o as u32));
}
