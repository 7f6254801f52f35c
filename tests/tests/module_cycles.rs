//! No import cycle between the modules of the engine or the app: `tools/module_cycles.py`
//! over `engine/src` and `app/src` (each file a module; a module's uses of its own ancestors
//! do not count). The checker is first shown to find a cycle in a small fixture tree, so the
//! test cannot pass by checking nothing. Without `python3` the test is skipped (listed by
//! `scripts/test.sh`), or fails when `CNS_REQUIRE_TOOLS` is set.

use std::process::{Command, Output};

use cns_edit_tests::repo_root;

/// Runs the checker on `dirs`, or `None` when there is no `python3` (printed).
fn check(dirs: &[&std::path::Path]) -> Option<Output> {
    let script = repo_root().join("tools/module_cycles.py");
    match Command::new("python3").arg(&script).args(dirs).output() {
        Ok(out) => Some(out),
        Err(e) => {
            let reason = format!("python3 cannot run ({e})");
            cns_edit_tests::skip("module_cycles", cns_edit_tests::Needs::Tools, &reason);
            None
        }
    }
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn the_checker_finds_a_cycle_and_ignores_parents() {
    let dir = tempfile::tempdir().expect("temp dir");
    let src = dir.path();
    std::fs::create_dir_all(src.join("a")).expect("dirs");
    std::fs::write(src.join("lib.rs"), "pub mod a;\npub mod b;\n").expect("lib");
    std::fs::write(
        src.join("a/mod.rs"),
        "//! a, using its child and b\npub mod child;\nuse crate::{b::Thing, a::child::C};\n",
    )
    .expect("a");
    std::fs::write(src.join("a/child.rs"), "use super::super::a::X;\n").expect("child");
    std::fs::write(
        src.join("b.rs"),
        "// crate::nothing in a comment\n#[cfg(test)]\nmod tests { use crate::a::child; }\n",
    )
    .expect("b");
    let Some(clean) = check(&[src]) else { return };
    assert!(clean.status.success(), "no cycle yet: {}", text(&clean));
    std::fs::write(src.join("b.rs"), "use crate::a::X;\n").expect("b");
    let Some(cyclic) = check(&[src]) else { return };
    let report = text(&cyclic);
    assert!(!cyclic.status.success(), "{report}");
    assert!(
        report.contains("  a -> b") && report.contains("  b -> a"),
        "{report}"
    );
}

#[test]
fn the_engine_and_the_app_have_no_import_cycle() {
    let root = repo_root();
    let (engine, app) = (root.join("engine/src"), root.join("app/src"));
    let Some(out) = check(&[&engine, &app]) else {
        return;
    };
    assert!(out.status.success(), "{}", text(&out));
}
