//! The fuzz targets' smoke run in the ordinary test suite: every reader a user can hand a file
//! to (OBJ, STL, PLY, OFF, glTF/GLB, binvox, `.cnslatent`, edit specs, model `config.json`, session
//! manifests) gets the fuzz seeds (`fuzz/seeds/`) and a few thousand deterministic mutations
//! of them (bit flips, byte changes, cuts, repeats, splices of two seeds, digits made huge),
//! and must return a shape that keeps its promises or an error, never panic. The
//! coverage-guided runs (`scripts/fuzz.sh`, libFuzzer, millions of inputs) stay out of the
//! default run: their instrumented build alone takes a quarter of an hour on two cores.

use std::path::{Path, PathBuf};

use cns_edit_engine::edit::session_file::Manifest;
use cns_edit_engine::edit::{ShapeLatent, spec};
use cns_edit_engine::geometry::import::parse_shape;
use cns_edit_engine::model::weights::parse_config;
use cns_edit_tests::repo_root;

/// Mutations per seed.
const MUTATIONS: usize = 2000;

/// The seeds of one fuzz target.
fn seeds(target: &str) -> Vec<Vec<u8>> {
    let dir = repo_root().join("fuzz/seeds").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no seeds", dir.display());
    files
        .iter()
        .map(|f| std::fs::read(f).expect("reads"))
        .collect()
}

/// xorshift64*: the same mutations every run.
struct Rng(u64);

impl Rng {
    fn below(&mut self, n: usize) -> usize {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 33) as usize % n.max(1)
    }
}

/// One to four random edits of `seed`, sometimes spliced with `other`.
fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8]) -> Vec<u8> {
    let mut data = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(data.len() + 1);
        match rng.below(7) {
            0 if !data.is_empty() => {
                let i = at.min(data.len() - 1);
                data[i] ^= 1 << rng.below(8);
            }
            1 if !data.is_empty() => {
                let i = at.min(data.len() - 1);
                data[i] = [0, 0xff, b'-', b'9', b'e', b'\n', b' ', b'"'][rng.below(8)];
            }
            2 => data.truncate(at),
            3 => {
                let len = rng.below(64).min(data.len() - at.min(data.len()));
                let chunk = data[at..at + len].to_vec();
                let repeated = chunk.iter().copied().cycle().take(len * (1 + rng.below(8)));
                data.splice(at..at, repeated).for_each(drop);
            }
            4 => {
                let from = rng.below(other.len() + 1);
                data.splice(at.., other[from..].iter().copied())
                    .for_each(drop);
            }
            5 => data
                .splice(at..at, b"99999999999".iter().copied())
                .for_each(drop),
            _ => data.splice(at..at, b"-1e39".iter().copied()).for_each(drop),
        }
    }
    data
}

/// Runs `read` on every seed and its mutations (a panic fails the test, naming the input).
fn smoke(target: &str, read: impl Fn(&[u8])) {
    let seeds = seeds(target);
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for (i, seed) in seeds.iter().enumerate() {
        read(seed);
        for _ in 0..MUTATIONS {
            let other = &seeds[rng.below(seeds.len())];
            let input = mutate(&mut rng, seed, other);
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read(&input)));
            if outcome.is_err() {
                let path = std::env::temp_dir().join(format!("fuzz-smoke-{target}-{i}.bin"));
                std::fs::write(&path, &input).expect("writes the input");
                panic!(
                    "{target}: the reader panicked on {} (seed {i})",
                    path.display()
                );
            }
        }
    }
}

fn shape(name: &'static str) -> impl Fn(&[u8]) {
    move |data: &[u8]| {
        if let Ok(shape) = parse_shape(Path::new(name), data) {
            shape
                .check_invariants()
                .unwrap_or_else(|e| panic!("{name}: accepted a broken shape: {e}"));
        }
    }
}

#[test]
fn mesh_readers_survive_mutated_files() {
    smoke("mesh_obj", shape("fuzz.obj"));
    smoke("mesh_stl", shape("fuzz.stl"));
    smoke("mesh_ply", shape("fuzz.ply"));
    smoke("mesh_off", shape("fuzz.off"));
    smoke("mesh_gltf", shape("fuzz.glb"));
    smoke("mesh_3mf", shape("fuzz.3mf"));
    smoke("binvox", shape("fuzz.binvox"));
}

#[test]
fn json_readers_survive_mutated_files() {
    smoke("latent", |data| {
        if let Ok((latent, _)) = ShapeLatent::parse_shape(Path::new("fuzz.cnslatent"), data) {
            latent.validate().expect("an accepted latent validates");
        }
    });
    smoke("edit_spec", |data| {
        if let Ok(text) = std::str::from_utf8(data)
            && let Ok(parsed) = spec::parse(text)
        {
            assert!((1..=spec::MAX_OPERATIONS).contains(&parsed.operations.len()));
        }
    });
    smoke("model_config", |data| {
        if let Ok(config) = parse_config(Path::new("fuzz/config.json"), data) {
            config.validate().expect("an accepted config validates");
        }
    });
    smoke("session_manifest", |data| {
        if let Ok(manifest) = Manifest::parse(Path::new("fuzz/session.json"), data) {
            assert!(manifest.current < manifest.entries.len());
        }
    });
}

/// The seeds themselves are what their readers accept (a seed that no longer parses would
/// leave its target fuzzing only error paths).
#[test]
fn every_seed_is_accepted() {
    for (target, name) in [
        ("mesh_obj", "s.obj"),
        ("mesh_stl", "s.stl"),
        ("mesh_ply", "s.ply"),
        ("mesh_off", "s.off"),
        ("binvox", "s.binvox"),
    ] {
        for seed in seeds(target) {
            parse_shape(Path::new(name), &seed).unwrap_or_else(|e| panic!("{target}: {e}"));
        }
    }
    for seed in seeds("mesh_gltf") {
        parse_shape(Path::new("s.gltf"), &seed).expect("glTF seed");
    }
    for seed in seeds("latent") {
        ShapeLatent::parse_shape(Path::new("s.cnslatent"), &seed).expect("latent seed");
    }
    for seed in seeds("edit_spec") {
        spec::parse(std::str::from_utf8(&seed).expect("utf-8")).expect("spec seed");
    }
    for seed in seeds("model_config") {
        parse_config(Path::new("config.json"), &seed).expect("config seed");
    }
    for seed in seeds("session_manifest") {
        Manifest::parse(Path::new("session.json"), &seed).expect("manifest seed");
    }
}
