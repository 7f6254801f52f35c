//! Fuzzes the edit spec reader: an accepted spec has 1 to `MAX_OPERATIONS` operations.
#![no_main]

use cns_edit_engine::edit::spec;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(parsed) = spec::parse(text) {
        let n = parsed.operations.len();
        assert!((1..=spec::MAX_OPERATIONS).contains(&n), "{n} operations");
    }
});
