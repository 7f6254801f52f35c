//! Fuzzes the 3MF reader (ZIP package, XML model, components): any bytes give a mesh that
//! keeps the readers' promises or an error, never a panic, a hang or an out-of-memory.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.3mf");
    if let Ok(shape) = cns_edit_engine::geometry::import::parse_shape(path, data)
        && let Err(broken) = shape.check_invariants()
    {
        panic!("the reader accepted a broken shape: {broken}");
    }
});
