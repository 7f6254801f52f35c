//! Fuzzes the model `config.json` reader: an accepted config passes the U-Net's checks.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz/config.json");
    if let Ok(config) = cns_edit_engine::model::weights::parse_config(path, data) {
        assert!(
            config.unet.validate().is_ok(),
            "an accepted config validates"
        );
    }
});
