//! The on-disk cache of a prepared dataset split: one flat binary file per split.
//!
//! # File format (version [`CACHE_FORMAT_VERSION`])
//!
//! | bytes | content |
//! |---|---|
//! | 0..8 | magic `CNSSHAPE` |
//! | 8..12 | format version, u32 little-endian |
//! | 12..20 | header length `H` in bytes, u64 little-endian |
//! | 20..20+H | [`CacheHeader`] as UTF-8 JSON, padded with spaces so the data starts at a multiple of 16 |
//! | 20+H.. | `records.len() * record_len` f32 little-endian, nothing after |
//!
//! Record `i` is shape `header.records[i]`: its coarse volume (`coarse_shape`, channel-major)
//! followed by its fine details (`fine_shapes`, coarsest level first), see
//! [`representation`](super::representation). The header also holds the settings the file was
//! built with, the shape ids, the normalisation statistics and a checksum of the data, so a
//! file is never mistaken for one built differently, and a truncated or corrupt file is
//! reported (naming the file), never read as data.

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::representation::Normalization;
use super::representation::RepresentationConfig;
use super::split::{Split, fnv1a64};
use crate::{Error, Result};

/// Version of the cache file format (and of what goes into it: bump it when the TSDF or
/// wavelet code changes its output, so old caches are rebuilt). 2: solids touching the
/// border of a voxel grid end at the grid's face (`tsdf_from_voxels`).
pub const CACHE_FORMAT_VERSION: u32 = 2;

/// The file's first bytes.
pub const MAGIC: &[u8; 8] = b"CNSSHAPE";

/// Bytes before the JSON header (magic, version, header length).
const PREAMBLE: usize = 20;

/// Largest header accepted (a guard against reading garbage lengths).
const MAX_HEADER: u64 = 256 << 20;

/// What a cache was built from and how; two caches with equal settings and ids hold the same
/// data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheSettings {
    /// The source, in words (e.g. `"shapenet-bench binvox"`).
    pub source: String,
    /// The representation the tensors are in.
    pub representation: RepresentationConfig,
    /// Fraction of the shapes held out for validation.
    pub validation_fraction: f64,
    /// Whether the training split also holds every shape mirrored along x.
    pub mirror_x: bool,
}

/// One record of a split file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CacheRecord {
    /// Shape id (the source file's stem).
    pub id: String,
    /// Whether this is the shape mirrored along x (an augmentation copy).
    #[serde(default)]
    pub mirrored: bool,
}

/// The JSON header of a split file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheHeader {
    /// [`CACHE_FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// The cache key (the folder name), see [`cache_key`].
    pub key: String,
    /// Which split the file holds.
    pub split: Split,
    /// How the data was built.
    pub settings: CacheSettings,
    /// Shape of the coarse part of a record, `[8, s, s, s]`.
    pub coarse_shape: [usize; 4],
    /// Shapes of the fine-detail levels of a record, coarsest first, each `[7, s, s, s]`.
    pub fine_shapes: Vec<[usize; 4]>,
    /// f32 values per record (coarse plus fine).
    pub record_len: usize,
    /// Normalisation of the coarse channels (over the training split's unmirrored shapes).
    pub coarse_norm: Normalization,
    /// Normalisation of each fine level's channels (same shapes).
    pub fine_norm: Vec<Normalization>,
    /// The records, in file order.
    pub records: Vec<CacheRecord>,
    /// [`data_checksum`] of the data section.
    pub data_checksum: u64,
}

/// A checksum of f32 data: FNV-1a over the little-endian 64-bit words of the data (a last odd
/// value padded with zeros), fast enough to verify gigabytes on load.
pub fn data_checksum(data: &[f32]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325_u64;
    let mut pairs = data.chunks_exact(2);
    for p in pairs.by_ref() {
        let w = u64::from(p[0].to_bits()) | (u64::from(p[1].to_bits()) << 32);
        h = (h ^ w).wrapping_mul(0x0000_0100_0000_01b3);
    }
    if let [last] = pairs.remainder() {
        h = (h ^ u64::from(last.to_bits())).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h ^ data.len() as u64
}

/// The cache key of `settings` and the source's shapes: 16 hex digits of [`fnv1a64`] over the
/// format version, the settings as JSON and every `(id, fingerprint)` pair (sorted by id). A
/// fingerprint is whatever identifies the shape's source data (e.g. its file size).
pub fn cache_key(settings: &CacheSettings, shapes: &[(String, u64)]) -> Result<String> {
    let json = serde_json::to_string(settings)
        .map_err(|e| Error::Invalid(format!("cache settings: {e}")))?;
    let mut text = format!("cns-edit shape cache v{CACHE_FORMAT_VERSION}\n{json}\n");
    let mut sorted: Vec<&(String, u64)> = shapes.iter().collect();
    sorted.sort();
    for (id, fingerprint) in sorted {
        text.push_str(id);
        text.push(' ');
        text.push_str(&fingerprint.to_string());
        text.push('\n');
    }
    Ok(format!("{:016x}", fnv1a64(text.as_bytes())))
}

/// Writes a split file atomically (a reader sees the old file or the whole new one).
///
/// Fails with [`Error::Invalid`] if `data` does not hold `records.len() * record_len` values,
/// or with an I/O error naming `path`.
pub fn write_split_file(path: &Path, header: &CacheHeader, data: &[f32]) -> Result<()> {
    let expected = header.records.len().checked_mul(header.record_len);
    if expected != Some(data.len()) {
        return Err(Error::Invalid(format!(
            "{}: {} values for {} records of {}",
            path.display(),
            data.len(),
            header.records.len(),
            header.record_len
        )));
    }
    let mut json = serde_json::to_vec(header)
        .map_err(|e| Error::Invalid(format!("{}: cache header: {e}", path.display())))?;
    while !(PREAMBLE + json.len()).is_multiple_of(16) {
        json.push(b' ');
    }
    crate::geometry::atomic::write_atomic(path, true, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&CACHE_FORMAT_VERSION.to_le_bytes())?;
        w.write_all(&(json.len() as u64).to_le_bytes())?;
        w.write_all(&json)?;
        write_f32s(w, data)
    })
}

fn write_f32s(w: &mut dyn Write, data: &[f32]) -> std::io::Result<()> {
    if cfg!(target_endian = "little") {
        for chunk in data.chunks(1 << 20) {
            w.write_all(bytemuck::cast_slice(chunk))?;
        }
    } else {
        let mut buf = Vec::with_capacity(4 << 16);
        for chunk in data.chunks(1 << 16) {
            buf.clear();
            chunk
                .iter()
                .for_each(|v| buf.extend_from_slice(&v.to_le_bytes()));
            w.write_all(&buf)?;
        }
    }
    Ok(())
}

/// Reads the preamble and header of a split file, leaving `file` at the start of the data.
fn read_header_from(path: &Path, file: &mut std::fs::File) -> Result<(CacheHeader, u64)> {
    let bad = |reason: String| Error::import(path, reason);
    let mut pre = [0u8; PREAMBLE];
    file.read_exact(&mut pre).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            bad("cache file is truncated (shorter than its preamble)".into())
        } else {
            Error::io(path, e)
        }
    })?;
    if &pre[..8] != MAGIC {
        return Err(bad("not a cns-edit shape cache file (bad magic)".into()));
    }
    let version = u32::from_le_bytes([pre[8], pre[9], pre[10], pre[11]]);
    if version != CACHE_FORMAT_VERSION {
        return Err(bad(format!(
            "cache format version {version}, this build reads {CACHE_FORMAT_VERSION}"
        )));
    }
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&pre[12..20]);
    let header_len = u64::from_le_bytes(len_bytes);
    let file_len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    if header_len > MAX_HEADER || PREAMBLE as u64 + header_len > file_len {
        return Err(bad(format!(
            "cache header length {header_len} does not fit the {file_len}-byte file \
             (truncated or corrupt)"
        )));
    }
    let mut json = vec![0u8; header_len as usize];
    file.read_exact(&mut json).map_err(|e| Error::io(path, e))?;
    let header: CacheHeader =
        serde_json::from_slice(&json).map_err(|e| bad(format!("corrupt cache header: {e}")))?;
    let data_bytes = file_len - PREAMBLE as u64 - header_len;
    Ok((header, data_bytes))
}

/// Reads only the header of a split file.
pub fn read_split_header(path: &Path) -> Result<CacheHeader> {
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    Ok(read_header_from(path, &mut file)?.0)
}

/// Reads a whole split file, checking its length and checksum.
///
/// Every inconsistency (wrong magic or version, truncated or overlong data, a header that
/// does not parse or does not add up, a checksum mismatch) is an [`Error::Import`] naming
/// `path`.
pub fn read_split_file(path: &Path) -> Result<(CacheHeader, Vec<f32>)> {
    let bad = |reason: String| Error::import(path, reason);
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let (header, data_bytes) = read_header_from(path, &mut file)?;
    if header.format_version != CACHE_FORMAT_VERSION {
        return Err(bad(format!(
            "cache header says format version {}, expected {CACHE_FORMAT_VERSION}",
            header.format_version
        )));
    }
    let coarse: usize = header.coarse_shape.iter().product();
    let fine: usize = header
        .fine_shapes
        .iter()
        .map(|s| s.iter().product::<usize>())
        .sum();
    if coarse + fine != header.record_len {
        return Err(bad(format!(
            "cache header is inconsistent: record length {} but shapes {:?} + {:?}",
            header.record_len, header.coarse_shape, header.fine_shapes
        )));
    }
    let values = header
        .records
        .len()
        .checked_mul(header.record_len)
        .ok_or_else(|| bad("cache header record count overflows".into()))?;
    let expected_bytes = (values as u64).checked_mul(4);
    if expected_bytes != Some(data_bytes) {
        return Err(bad(format!(
            "cache data has {data_bytes} bytes, the header describes {} records of {} f32 \
             ({} bytes): the file is truncated or corrupt",
            header.records.len(),
            header.record_len,
            expected_bytes.map_or_else(|| "too many".to_string(), |b| b.to_string())
        )));
    }
    let mut data = vec![0f32; values];
    file.read_exact(bytemuck::cast_slice_mut(&mut data))
        .map_err(|e| Error::io(path, e))?;
    if cfg!(target_endian = "big") {
        data.iter_mut()
            .for_each(|v| *v = f32::from_bits(u32::from_le(v.to_bits())));
    }
    let sum = data_checksum(&data);
    if sum != header.data_checksum {
        return Err(bad(format!(
            "cache data checksum {sum:016x} differs from the header's {:016x} (corrupt file)",
            header.data_checksum
        )));
    }
    Ok((header, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(records: usize, record_len: usize, data: &[f32]) -> CacheHeader {
        CacheHeader {
            format_version: CACHE_FORMAT_VERSION,
            key: "k".into(),
            split: Split::Train,
            settings: CacheSettings {
                source: "test".into(),
                representation: RepresentationConfig::default(),
                validation_fraction: 0.1,
                mirror_x: false,
            },
            coarse_shape: [2, 1, 1, 1],
            fine_shapes: vec![[1, 1, 1, 1]],
            record_len,
            coarse_norm: Normalization::identity(2),
            fine_norm: vec![Normalization::identity(1)],
            records: (0..records)
                .map(|i| CacheRecord {
                    id: format!("s{i}"),
                    mirrored: false,
                })
                .collect(),
            data_checksum: data_checksum(data),
        }
    }

    #[test]
    fn round_trip_and_corruption_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("train.bin");
        let data: Vec<f32> = (0..15).map(|i| i as f32 * 0.5 - 2.0).collect();
        let h = header(5, 3, &data);
        write_split_file(&path, &h, &data).unwrap();
        let (h2, d2) = read_split_file(&path).unwrap();
        assert_eq!(h2, h);
        assert_eq!(d2, data);
        assert_eq!(read_split_header(&path).unwrap(), h);
        let bytes = std::fs::read(&path).unwrap();

        let check = |bytes: &[u8], what: &str| {
            std::fs::write(&path, bytes).unwrap();
            let msg = read_split_file(&path).unwrap_err().to_string();
            assert!(msg.contains("train.bin"), "{what}: {msg}");
            println!("{what}: {msg}");
        };
        check(&bytes[..bytes.len() - 4], "truncated data");
        check(&bytes[..30], "truncated header");
        check(&bytes[..5], "truncated preamble");
        check(&[], "empty");
        let mut flipped = bytes.clone();
        let last = flipped.len() - 2;
        flipped[last] ^= 0x40;
        check(&flipped, "flipped data bit");
        let mut garbage = bytes.clone();
        garbage[25] = b'#';
        check(&garbage, "garbage header");
        let mut long = bytes.clone();
        long[12..20].copy_from_slice(&u64::MAX.to_le_bytes());
        check(&long, "huge header length");
        let mut extra = bytes.clone();
        extra.extend_from_slice(&[0; 4]);
        check(&extra, "trailing data");
        // Wrong value count is refused at write time.
        assert!(write_split_file(&path, &h, &data[..14]).is_err());
    }

    #[test]
    fn key_depends_on_settings_and_ids_not_order() {
        let h = header(0, 3, &[]);
        let a = vec![("a".to_string(), 1u64), ("b".to_string(), 2)];
        let b = vec![("b".to_string(), 2u64), ("a".to_string(), 1)];
        let k = cache_key(&h.settings, &a).unwrap();
        assert_eq!(k.len(), 16);
        assert_eq!(k, cache_key(&h.settings, &b).unwrap());
        assert_ne!(k, cache_key(&h.settings, &a[..1]).unwrap());
        let mut s = h.settings.clone();
        s.mirror_x = true;
        assert_ne!(k, cache_key(&s, &a).unwrap());
        let mut s = h.settings.clone();
        s.representation.truncation = 0.08;
        assert_ne!(k, cache_key(&s, &a).unwrap());
    }
}
