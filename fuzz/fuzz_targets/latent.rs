//! Fuzzes the `.cnslatent` reader: a latent it accepts passes its own checks.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = std::path::Path::new("fuzz.cnslatent");
    if let Ok((latent, exact)) = cns_edit_engine::edit::ShapeLatent::parse_shape(path, data) {
        assert!(latent.validate().is_ok(), "an accepted latent validates");
        if let Some(volume) = exact {
            assert_eq!(
                volume.data.len(),
                volume.n.pow(3),
                "the exact TSDF is whole"
            );
        }
    }
});
