//! The build script of the engine and of `tests/` (both one level below the workspace root,
//! so one relative path finds the data). Sets `cfg(shared_data)` when the research data is
//! beside the clone (`../shared/data`), so the tests that read it are reported as ignored
//! ("needs ../shared/data") where it is not, instead of passing without running. With
//! `CNS_REQUIRE_DATA` set (CI) a missing folder is a build error.

use std::path::Path;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(shared_data)");
    println!("cargo::rerun-if-env-changed=CNS_REQUIRE_DATA");
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    println!("cargo::rerun-if-changed={}", data.display());
    if data.is_dir() {
        println!("cargo::rustc-cfg=shared_data");
    } else if std::env::var_os("CNS_REQUIRE_DATA").is_some() {
        panic!(
            "CNS_REQUIRE_DATA is set but {} does not exist: the data tests cannot run",
            data.display()
        );
    }
}
