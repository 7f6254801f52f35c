//! Deterministic train/validation split by shape id.
//!
//! Whether a shape is held out depends on its id string alone, through a stable hash
//! ([`stable_hash`]: FNV-1a 64 followed by a SplitMix64 finaliser, both fixed by their
//! definitions, unlike std's randomly seeded `RandomState`). Adding or removing other files
//! never moves a shape between the splits, and every machine and build agrees on the split.

/// Default fraction of the shapes held out for validation (about 137 of the 1713 benches).
pub const DEFAULT_VALIDATION_FRACTION: f64 = 0.08;

/// Fraction held out of the ModelNet10 chairs: 112 of the 889 non-empty chairs, so that the
/// chair category also keeps at least 100 validation shapes (the bench fraction would hold
/// out only 63).
pub const CHAIR_VALIDATION_FRACTION: f64 = 0.14;

/// Which part of a dataset a shape belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Shapes the model is trained on.
    Train,
    /// Held-out shapes, for validation metrics only.
    Validation,
}

impl Split {
    /// Both splits, train first.
    pub const ALL: [Split; 2] = [Split::Train, Split::Validation];

    /// Lower-case name (`"train"`, `"validation"`), also the cache file stem.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "validation",
        }
    }
}

/// 64-bit FNV-1a hash of `bytes` (offset basis `0xcbf29ce484222325`, prime `0x100000001b3`).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325_u64;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// SplitMix64's finaliser: spreads every input bit over all output bits.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Stable hash of a shape id: [`fnv1a64`] of its UTF-8 bytes, finalised with SplitMix64 so
/// the high bits (which decide the split) are well mixed even for ids differing in one byte.
pub fn stable_hash(id: &str) -> u64 {
    mix64(fnv1a64(id.as_bytes()))
}

/// Whether shape `id` is held out for validation when a `fraction` (0 to 1) of the shapes is:
/// true iff `stable_hash(id) / 2^64 < fraction`.
pub fn is_validation(id: &str, fraction: f64) -> bool {
    // 2^-64: maps the hash to [0, 1).
    let u = stable_hash(id) as f64 * (1.0 / 18_446_744_073_709_551_616.0);
    u < fraction
}

/// The split shape `id` belongs to (see [`is_validation`]).
pub fn split_of(id: &str, validation_fraction: f64) -> Split {
    if is_validation(id, validation_fraction) {
        Split::Validation
    } else {
        Split::Train
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::test_data_dir;

    #[test]
    fn fnv_matches_the_reference_values() {
        // Reference values from the FNV specification's test suite.
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn split_is_pinned_per_id() {
        // Pinned so that a change to the hash (which would silently move shapes between the
        // splits and leak validation shapes into training) fails here.
        let ids = [
            "106494f75125eea6adf66a6d73888234",
            "10654ea604644c8eca7ed590d69b9804",
            "107c0b6b32282102493c8fb81dc7c4da",
        ];
        let hashes: Vec<u64> = ids.iter().map(|id| stable_hash(id)).collect();
        assert_eq!(hashes, PINNED_HASHES, "stable_hash changed: {hashes:#x?}");
        // Per id: the answer never depends on which other ids exist.
        let alone: Vec<bool> = ids.iter().map(|id| is_validation(id, 0.5)).collect();
        let mut more: Vec<String> = ids.iter().map(|s| s.to_string()).collect();
        more.extend((0..50).map(|i| format!("extra{i}")));
        let with_more: Vec<bool> = more[..3].iter().map(|id| is_validation(id, 0.5)).collect();
        assert_eq!(alone, with_more);
        assert!(!is_validation(ids[0], 0.0));
        assert!(is_validation(ids[0], 1.0));
    }

    const PINNED_HASHES: [u64; 3] = [
        0x46cd_e43b_5e45_08ef,
        0x975f_855f_b40a_135a,
        0xfee8_d732_68d2_a74b,
    ];

    #[test]
    fn fraction_is_respected_on_synthetic_ids() {
        let n = 20_000;
        let val = (0..n)
            .filter(|i| is_validation(&format!("{i:032x}"), DEFAULT_VALIDATION_FRACTION))
            .count();
        let frac = val as f64 / n as f64;
        assert!((frac - DEFAULT_VALIDATION_FRACTION).abs() < 0.01, "{frac}");
        // Monotone in the fraction: a larger fraction only adds shapes.
        for i in 0..1000 {
            let id = format!("s{i}");
            if is_validation(&id, 0.05) {
                assert!(is_validation(&id, 0.08));
            }
        }
    }

    #[test]
    #[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
    fn bench_ids_split_at_the_default_fraction() {
        let Some(dir) = test_data_dir("shapenet-bench") else {
            return;
        };
        let mut ids: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let p = e.path();
                (p.extension()? == "binvox").then(|| p.file_stem()?.to_str().map(String::from))?
            })
            .collect();
        ids.sort();
        let val: Vec<&String> = ids
            .iter()
            .filter(|id| is_validation(id, DEFAULT_VALIDATION_FRACTION))
            .collect();
        println!("{} of {} bench ids are validation", val.len(), ids.len());
        assert!(val.len() >= 100, "only {} validation ids", val.len());
        assert!(val.len() <= 180, "{} validation ids", val.len());
        // Removing half of the other files changes nothing for the rest.
        let half: Vec<&String> = ids
            .iter()
            .step_by(2)
            .filter(|id| is_validation(id, DEFAULT_VALIDATION_FRACTION))
            .collect();
        assert!(half.iter().all(|id| val.contains(id)));
    }

    #[test]
    fn chair_ids_keep_at_least_100_validation_shapes() {
        // The chair dataset names its shapes by array index (chair 0 is empty and skipped).
        let ids: Vec<String> = (1..890).map(|i| format!("chair_{i:04}")).collect();
        let val = ids
            .iter()
            .filter(|id| is_validation(id, CHAIR_VALIDATION_FRACTION))
            .count();
        assert_eq!(val, 112);
        let at_bench_fraction = ids
            .iter()
            .filter(|id| is_validation(id, DEFAULT_VALIDATION_FRACTION))
            .count();
        assert!(at_bench_fraction < 100, "{at_bench_fraction}");
    }
}
