//! Reading numpy `.npy` arrays (optionally gzip-compressed, `.npy.gz`), and the ModelNet10
//! chairs stored that way.
//!
//! # Format
//!
//! `\x93NUMPY`, a major and minor version byte, the header length (u16 little-endian for
//! version 1, u32 for versions 2 and 3), then the header: a Python dict literal
//! `{'descr': '<f8', 'fortran_order': False, 'shape': (890, 1, 32, 32, 32), }` padded with
//! spaces and a newline; the raw array data follows. Supported: `f8`, `f4` (either byte
//! order), `b1` and `u1` (`|` or `<`/`>`), C order, any shape (`()` is a scalar).
//!
//! # The chairs
//!
//! `modelnet10-chair/chair.npy.gz` holds 890 chairs as 32^3 occupancy, float64 0/1, shape
//! `(890, 1, 32, 32, 32)`, indexed `[chair, 0, a, b, c]`. Looking at the data (test
//! `chair_axes_and_up`, over the first 200 chairs): axis `c` is up, with the legs standing on
//! `c = 0` and the backrest rising to the top (the chairs are scaled so their height spans the
//! grid: 828 of the 889 non-empty chairs touch `c = 0`, 830 reach `c = 31`); axis `b` is front
//! to back, the backrest at high `b` (above the seat the mean `b` of the occupied voxels moves
//! from the middle, 15, to 23); axis `a` is left-right, mirror-symmetric (mean 15.5 on every
//! layer). [`chair_grids`] maps file index `(a, b, c)` to engine voxel
//! `(x, y, z) = (A - 1 - a, c, b)`: a proper rotation (determinant +1, no mirroring) that
//! makes the engine's y up and puts the backrest at +z, as on the ShapeNet benches (on 68% of
//! the first 80 benches the top tenth of the height leans towards +z of the bench's centre).
//!
//! Chair 0 of the shipped file is empty (no occupied voxel); [`chair_tsdfs`] and the chair
//! dataset skip empty chairs.

use std::io::Read;
use std::path::Path;

use glam::Vec3;
use rayon::prelude::*;

use crate::geometry::Volume;
use crate::geometry::binvox::VoxelGrid;
use crate::geometry::tsdf::{self, TsdfParams};
use crate::{Error, Result};

/// Largest header accepted.
const MAX_HEADER: usize = 1 << 20;

/// The element type of an array.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NpyDtype {
    /// `f8`: 64-bit float.
    F64,
    /// `f4`: 32-bit float.
    F32,
    /// `b1`: bool, one byte each.
    Bool,
    /// `u1`: unsigned byte.
    U8,
}

impl NpyDtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            NpyDtype::F64 => 8,
            NpyDtype::F32 => 4,
            NpyDtype::Bool | NpyDtype::U8 => 1,
        }
    }
}

/// The values of an array, in C order.
#[derive(Clone, Debug, PartialEq)]
pub enum NpyData {
    /// `f8` values.
    F64(Vec<f64>),
    /// `f4` values.
    F32(Vec<f32>),
    /// `b1` values.
    Bool(Vec<bool>),
    /// `u1` values.
    U8(Vec<u8>),
}

/// A numpy array: its shape and its values in C order.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    /// Extent of each axis (empty for a scalar).
    pub shape: Vec<usize>,
    /// The values (`shape.iter().product()` of them).
    pub data: NpyData,
}

impl NpyArray {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match &self.data {
            NpyData::F64(v) => v.len(),
            NpyData::F32(v) => v.len(),
            NpyData::Bool(v) => v.len(),
            NpyData::U8(v) => v.len(),
        }
    }

    /// Whether the array has no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` (C order) as f64 (bools as 0 or 1); `None` past the end.
    pub fn get_f64(&self, i: usize) -> Option<f64> {
        match &self.data {
            NpyData::F64(v) => v.get(i).copied(),
            NpyData::F32(v) => v.get(i).map(|&x| f64::from(x)),
            NpyData::Bool(v) => v.get(i).map(|&x| f64::from(u8::from(x))),
            NpyData::U8(v) => v.get(i).map(|&x| f64::from(x)),
        }
    }

    /// All values as f32.
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            NpyData::F64(v) => v.iter().map(|&x| x as f32).collect(),
            NpyData::F32(v) => v.clone(),
            NpyData::Bool(v) => v.iter().map(|&x| f32::from(u8::from(x))).collect(),
            NpyData::U8(v) => v.iter().map(|&x| f32::from(x)).collect(),
        }
    }
}

/// The parsed header of a `.npy` file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    /// Element type.
    pub dtype: NpyDtype,
    /// Whether multi-byte elements are big-endian.
    pub big_endian: bool,
    /// Extent of each axis.
    pub shape: Vec<usize>,
}

/// Opens `path` as a byte stream, gunzipping it if its name ends in `.gz`.
fn open(path: &Path) -> Result<Box<dyn Read>> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let file = std::io::BufReader::new(file);
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gz"))
    {
        Ok(Box::new(flate2::read::MultiGzDecoder::new(file)))
    } else {
        Ok(Box::new(file))
    }
}

fn read_err(path: &Path, e: std::io::Error, what: &str) -> Error {
    match e.kind() {
        std::io::ErrorKind::UnexpectedEof => {
            Error::import(path, format!("npy file is truncated ({what})"))
        }
        std::io::ErrorKind::InvalidInput | std::io::ErrorKind::InvalidData => {
            Error::import(path, format!("corrupt compressed data ({what}): {e}"))
        }
        _ => Error::io(path, e),
    }
}

/// Reads the preamble and header from `r`, leaving it at the start of the data.
fn read_header(path: &Path, r: &mut dyn Read) -> Result<NpyHeader> {
    let bad = |reason: String| Error::import(path, reason);
    let mut pre = [0u8; 8];
    r.read_exact(&mut pre)
        .map_err(|e| read_err(path, e, "in the preamble"))?;
    if &pre[..6] != b"\x93NUMPY" {
        return Err(bad("not a numpy .npy file (bad magic)".into()));
    }
    let header_len = match pre[6] {
        1 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)
                .map_err(|e| read_err(path, e, "in the preamble"))?;
            usize::from(u16::from_le_bytes(b))
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            r.read_exact(&mut b)
                .map_err(|e| read_err(path, e, "in the preamble"))?;
            u32::from_le_bytes(b) as usize
        }
        v => return Err(bad(format!("unsupported npy version {v}.{}", pre[7]))),
    };
    if header_len > MAX_HEADER {
        return Err(bad(format!(
            "npy header of {header_len} bytes is implausibly long"
        )));
    }
    let mut text = vec![0u8; header_len];
    r.read_exact(&mut text)
        .map_err(|e| read_err(path, e, "in the header"))?;
    let text = String::from_utf8_lossy(&text);
    parse_header(&text).map_err(|reason| bad(format!("npy header {}: {reason}", text.trim())))
}

/// The text after `'key':` in a header dict.
fn dict_value<'a>(text: &'a str, key: &str) -> std::result::Result<&'a str, String> {
    for quote in ['\'', '"'] {
        let pattern = format!("{quote}{key}{quote}");
        if let Some(at) = text.find(&pattern) {
            let rest = text[at + pattern.len()..].trim_start();
            return rest
                .strip_prefix(':')
                .map(str::trim_start)
                .ok_or_else(|| format!("no ':' after '{key}'"));
        }
    }
    Err(format!("has no '{key}'"))
}

fn parse_header(text: &str) -> std::result::Result<NpyHeader, String> {
    let descr_text = dict_value(text, "descr")?;
    let quote = descr_text
        .chars()
        .next()
        .filter(|c| *c == '\'' || *c == '"')
        .ok_or("'descr' is not a string (structured dtypes are not supported)")?;
    let descr = descr_text[1..]
        .split(quote)
        .next()
        .ok_or("unterminated 'descr'")?;
    let (order, code) = match descr.chars().next() {
        Some(c @ ('<' | '>' | '|' | '=')) => (c, &descr[1..]),
        _ => ('=', descr),
    };
    let dtype = match code {
        "f8" => NpyDtype::F64,
        "f4" => NpyDtype::F32,
        "b1" | "?" => NpyDtype::Bool,
        "u1" | "B" => NpyDtype::U8,
        other => {
            return Err(format!(
                "unsupported dtype '{other}' (supported: f8, f4, b1, u1)"
            ));
        }
    };
    let big_endian = order == '>' || (order == '=' && cfg!(target_endian = "big"));

    let fortran = dict_value(text, "fortran_order")?;
    if fortran.starts_with("True") {
        return Err("Fortran-ordered arrays are not supported (save with C order)".into());
    }
    if !fortran.starts_with("False") {
        return Err("'fortran_order' is neither True nor False".into());
    }

    let shape_text = dict_value(text, "shape")?;
    let inner = shape_text
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or("'shape' is not a tuple")?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.trim_end_matches('L')
                .parse::<usize>()
                .map_err(|_| format!("bad extent '{s}' in 'shape'"))
        })
        .collect::<std::result::Result<Vec<usize>, String>>()?;
    Ok(NpyHeader {
        dtype,
        big_endian,
        shape,
    })
}

/// Reads only the header of a `.npy` or `.npy.gz` file.
pub fn read_npy_header(path: &Path) -> Result<NpyHeader> {
    let mut r = open(path)?;
    read_header(path, &mut r)
}

/// Reads a `.npy` or `.npy.gz` array (see the module docs for what is supported).
///
/// Truncated, overlong or corrupt files and unsupported headers are [`Error::Import`]s
/// naming `path`.
pub fn read_npy(path: &Path) -> Result<NpyArray> {
    let bad = |reason: String| Error::import(path, reason);
    let mut r = open(path)?;
    let header = read_header(path, &mut r)?;
    let count = header
        .shape
        .iter()
        .try_fold(1usize, |a, &n| a.checked_mul(n))
        .ok_or_else(|| bad(format!("npy shape {:?} overflows", header.shape)))?;
    let bytes = count
        .checked_mul(header.dtype.size())
        .ok_or_else(|| bad(format!("npy shape {:?} overflows", header.shape)))?;
    // Grow with the data actually present, so a lying header cannot allocate gigabytes.
    let mut raw = Vec::with_capacity(bytes.min(1 << 28));
    (&mut r)
        .take(bytes as u64)
        .read_to_end(&mut raw)
        .map_err(|e| read_err(path, e, "in the data"))?;
    if raw.len() < bytes {
        return Err(bad(format!(
            "npy data is truncated: {} of {bytes} bytes for shape {:?}",
            raw.len(),
            header.shape
        )));
    }
    let mut extra = [0u8; 1];
    let more = r
        .read(&mut extra)
        .map_err(|e| read_err(path, e, "after the data"))?;
    if more > 0 {
        return Err(bad(format!(
            "npy file has data past the {bytes} bytes its shape {:?} needs",
            header.shape
        )));
    }
    let be = header.big_endian;
    let data = match header.dtype {
        NpyDtype::F64 => NpyData::F64(
            raw.chunks_exact(8)
                .map(|c| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(c);
                    if be {
                        f64::from_be_bytes(b)
                    } else {
                        f64::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        NpyDtype::F32 => NpyData::F32(
            raw.chunks_exact(4)
                .map(|c| {
                    let b = [c[0], c[1], c[2], c[3]];
                    if be {
                        f32::from_be_bytes(b)
                    } else {
                        f32::from_le_bytes(b)
                    }
                })
                .collect(),
        ),
        NpyDtype::Bool => NpyData::Bool(raw.iter().map(|&b| b != 0).collect()),
        NpyDtype::U8 => NpyData::U8(raw),
    };
    Ok(NpyArray {
        shape: header.shape,
        data,
    })
}

/// The engine voxel `(x, y, z)` of chair file index `(a, b, c)` in an `A x B x C` array
/// (see the module docs): `x = A - 1 - a`, `y = c` (up), `z = b` (backrest towards +z).
pub fn chair_voxel_from_file(dims: [usize; 3], a: usize, b: usize, c: usize) -> [usize; 3] {
    [dims[0] - 1 - a, c, b]
}

/// The engine grid extents of an `A x B x C` chair array: `[A, C, B]`.
pub fn chair_dims_from_file(dims: [usize; 3]) -> [usize; 3] {
    [dims[0], dims[2], dims[1]]
}

/// Reads the chairs of a `(N, 1, A, B, C)` (or `(N, A, B, C)`) occupancy array as voxel grids
/// in the engine's axes (y up, see the module docs). Values above 0.5 are occupied. The grids
/// span `[-1, 1]` per axis (`translate -1`, `scale 2`), cubic or not.
pub fn chair_grids(path: &Path) -> Result<Vec<VoxelGrid>> {
    let array = read_npy(path)?;
    let (n, [da, db, dc]) = match array.shape.as_slice() {
        &[n, 1, a, b, c] | &[n, a, b, c] => (n, [a, b, c]),
        other => {
            return Err(Error::import(
                path,
                format!("expected occupancy of shape (N, 1, A, B, C), got {other:?}"),
            ));
        }
    };
    let per = da * db * dc;
    let dims = chair_dims_from_file([da, db, dc]);
    let grids = (0..n)
        .into_par_iter()
        .map(|s| {
            let mut grid = VoxelGrid::new(dims, Vec3::splat(-1.0), 2.0);
            for a in 0..da {
                for b in 0..db {
                    for c in 0..dc {
                        let i = s * per + (a * db + b) * dc + c;
                        if array.get_f64(i).is_some_and(|v| v > 0.5) {
                            let [x, y, z] = chair_voxel_from_file([da, db, dc], a, b, c);
                            grid.set(x, y, z, true);
                        }
                    }
                }
            }
            grid
        })
        .collect();
    Ok(grids)
}

/// TSDF of one chair grid in its canonical frame (the same path as the benches' binvox
/// solids); `Error::Import` naming `path` and the chair index for an empty chair.
pub fn chair_tsdf(
    path: &Path,
    index: usize,
    grid: &VoxelGrid,
    params: &TsdfParams,
) -> Result<Volume> {
    let frame = tsdf::voxel_frame(grid)
        .ok_or_else(|| Error::import(path, format!("chair {index} has no occupied voxel")))?;
    tsdf::tsdf_from_voxels(grid, &frame, params)
        .map_err(|e| Error::import(path, format!("chair {index}: {e}")))
}

/// TSDFs of the first `limit` (all if `None`) chairs of `path`, through the same
/// `voxel_frame` + `tsdf_from_voxels` path as the benches, in parallel, each with its index in
/// the array; empty chairs are skipped (and not counted towards `limit`).
/// `progress(done, total)` after each.
pub fn chair_tsdfs(
    path: &Path,
    params: &TsdfParams,
    limit: Option<usize>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<(usize, Volume)>> {
    let grids = chair_grids(path)?;
    let mut chosen: Vec<(usize, &VoxelGrid)> = grids
        .iter()
        .enumerate()
        .filter(|(_, g)| g.occupied.iter().any(|&v| v))
        .collect();
    if let Some(limit) = limit {
        chosen.truncate(limit);
    }
    let total = chosen.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    chosen
        .par_iter()
        .map(|&(i, grid)| {
            let v = chair_tsdf(path, i, grid, params)?;
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            progress(d, total);
            Ok((i, v))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::test_data_dir;

    fn npy_bytes(version: u8, dict: &str, data: &[u8]) -> Vec<u8> {
        let mut header = dict.as_bytes().to_vec();
        let pre = if version == 1 { 10 } else { 12 };
        while !(pre + header.len() + 1).is_multiple_of(64) {
            header.push(b' ');
        }
        header.push(b'\n');
        let mut out = b"\x93NUMPY".to_vec();
        out.extend_from_slice(&[version, 0]);
        if version == 1 {
            out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        } else {
            out.extend_from_slice(&(header.len() as u32).to_le_bytes());
        }
        out.extend_from_slice(&header);
        out.extend_from_slice(data);
        out
    }

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let path = dir.join(name);
        if name.ends_with(".gz") {
            let f = std::fs::File::create(&path).unwrap();
            let mut gz = flate2::write::GzEncoder::new(f, flate2::Compression::fast());
            std::io::Write::write_all(&mut gz, bytes).unwrap();
            gz.finish().unwrap();
        } else {
            std::fs::write(&path, bytes).unwrap();
        }
        path
    }

    #[test]
    fn reads_every_supported_dtype() {
        let dir = tempfile::tempdir().unwrap();
        let f64s: Vec<u8> = [1.5f64, -2.0, 3.25, 0.0, 7.0, 8.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
        for (name, version) in [("a.npy", 1), ("a2.npy", 2), ("a.npy.gz", 1)] {
            let p = write(dir.path(), name, &npy_bytes(version, dict, &f64s));
            let a = read_npy(&p).unwrap();
            assert_eq!(a.shape, vec![2, 3]);
            assert_eq!(a.data, NpyData::F64(vec![1.5, -2.0, 3.25, 0.0, 7.0, 8.0]));
            assert_eq!(read_npy_header(&p).unwrap().shape, vec![2, 3]);
        }
        let f32be: Vec<u8> = [1.0f32, -0.5]
            .iter()
            .flat_map(|v| v.to_be_bytes())
            .collect();
        let p = write(
            dir.path(),
            "b.npy",
            &npy_bytes(
                1,
                "{'descr': '>f4', 'fortran_order': False, 'shape': (2,), }",
                &f32be,
            ),
        );
        assert_eq!(read_npy(&p).unwrap().data, NpyData::F32(vec![1.0, -0.5]));
        let p = write(
            dir.path(),
            "c.npy",
            &npy_bytes(
                1,
                "{'descr': '|b1', 'fortran_order': False, 'shape': (1, 1, 3), }",
                &[1, 0, 1],
            ),
        );
        let a = read_npy(&p).unwrap();
        assert_eq!(a.data, NpyData::Bool(vec![true, false, true]));
        assert_eq!(a.to_f32(), vec![1.0, 0.0, 1.0]);
        let p = write(
            dir.path(),
            "d.npy",
            &npy_bytes(
                1,
                "{'descr': '|u1', 'fortran_order': False, 'shape': (), }",
                &[9],
            ),
        );
        let a = read_npy(&p).unwrap();
        assert_eq!((a.shape.len(), a.data), (0, NpyData::U8(vec![9])));
    }

    #[test]
    fn bad_files_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let f64s: Vec<u8> = (0..6).flat_map(|v| f64::from(v).to_le_bytes()).collect();
        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
        let good = npy_bytes(1, dict, &f64s);
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("trunc_data.npy", good[..good.len() - 3].to_vec()),
            ("trunc_head.npy", good[..20].to_vec()),
            ("empty.npy", vec![]),
            ("magic.npy", b"PK\x03\x04 not numpy at all".to_vec()),
            ("extra.npy", [good.clone(), vec![0; 8]].concat()),
            ("trunc.npy.gz", good[..good.len() - 9].to_vec()),
            (
                "fortran.npy",
                npy_bytes(
                    1,
                    "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3), }",
                    &f64s,
                ),
            ),
            (
                "dtype.npy",
                npy_bytes(
                    1,
                    "{'descr': '<c16', 'fortran_order': False, 'shape': (2,), }",
                    &f64s,
                ),
            ),
            (
                "shape.npy",
                npy_bytes(
                    1,
                    "{'descr': '<f8', 'fortran_order': False, 'shape': (2, x), }",
                    &f64s,
                ),
            ),
            (
                "huge.npy",
                npy_bytes(
                    1,
                    "{'descr': '<f8', 'fortran_order': False, 'shape': (100000000000, 1000), }",
                    &f64s,
                ),
            ),
        ];
        for (name, bytes) in cases {
            let p = write(dir.path(), name, &bytes);
            let msg = read_npy(&p).unwrap_err().to_string();
            assert!(msg.contains(name), "{name}: {msg}");
            println!("{name}: {msg}");
        }
        // Not gzip at all, with a .gz name.
        let p = dir.path().join("plain.npy.gz");
        std::fs::write(&p, &good).unwrap();
        let msg = read_npy(&p).unwrap_err().to_string();
        assert!(msg.contains("plain.npy.gz"), "{msg}");
    }

    #[test]
    #[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
    fn chair_axes_and_up() {
        let Some(dir) = test_data_dir("modelnet10-chair") else {
            return;
        };
        let path = dir.join("chair.npy.gz");
        let header = read_npy_header(&path).unwrap();
        assert_eq!(header.shape, vec![890, 1, 32, 32, 32]);
        assert_eq!(header.dtype, NpyDtype::F64);
        let raw = read_npy(&path).unwrap();
        assert!(matches!(raw.data, NpyData::F64(_)));
        // Occupancy per layer along each file axis, summed over the first 50 chairs.
        let mut profile = [[0usize; 32]; 3];
        for s in 0..50 {
            for a in 0..32 {
                for b in 0..32 {
                    for c in 0..32 {
                        if raw.get_f64(((s * 32 + a) * 32 + b) * 32 + c).unwrap() > 0.5 {
                            profile[0][a] += 1;
                            profile[1][b] += 1;
                            profile[2][c] += 1;
                        }
                    }
                }
            }
        }
        for (axis, p) in profile.iter().enumerate() {
            println!("file axis {axis} profile: {p:?}");
        }
        let grids = chair_grids(&path).unwrap();
        assert_eq!(grids.len(), 890);
        assert_eq!(grids[0].count(), 0, "chair 0 of the shipped file is empty");
        // In engine axes: y up (legs on the lowest layer, backrest above the seat at +z),
        // x mirror-symmetric.
        let (mut back_at_plus_z, mut chairs, mut on_floor) = (0, 0, 0);
        for g in grids.iter().skip(1).take(200) {
            let (lo, hi) = g.occupied_bounds().unwrap();
            on_floor += usize::from(lo[1] == 0);
            let (mut sum_z, mut n, mut top_z, mut top_n, mut sum_x) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for x in 0..32 {
                for y in 0..32 {
                    for z in 0..32 {
                        if g.get(x, y, z) {
                            sum_z += z as f64;
                            sum_x += x as f64;
                            n += 1.0;
                            if 4 * (y - lo[1]) >= 3 * (hi[1] - lo[1]) {
                                top_z += z as f64;
                                top_n += 1.0;
                            }
                        }
                    }
                }
            }
            let mid_x = 0.5 * (lo[0] + hi[0]) as f64;
            assert!((sum_x / n - mid_x).abs() < 2.5, "x is the symmetric axis");
            chairs += 1;
            if top_z / top_n > sum_z / n {
                back_at_plus_z += 1;
            }
        }
        println!(
            "{back_at_plus_z} of {chairs} chairs have their top quarter at +z, \
             {on_floor} stand on layer y = 0"
        );
        assert!(on_floor * 10 >= chairs * 9, "y is up, the legs at y = 0");
        assert!(back_at_plus_z * 10 >= chairs * 8);
        let (lo, hi) = grids[1].occupied_bounds().unwrap();
        println!("chair 1 occupied voxels (engine x, y, z): {lo:?} ..= {hi:?}");

        let params = TsdfParams::with_resolution(64);
        let start = std::time::Instant::now();
        let tsdfs = chair_tsdfs(&path, &params, Some(8), &|_, _| {}).unwrap();
        assert_eq!(tsdfs.len(), 8);
        assert_eq!(tsdfs[0].0, 1, "the empty chair 0 is skipped");
        let frame = tsdf::voxel_frame(&grids[1]).unwrap();
        let direct = tsdf::tsdf_from_voxels(&grids[1], &frame, &params).unwrap();
        assert_eq!(tsdfs[0].1, direct);
        // Canonical frame: the chair's tallest or widest side spans [-0.9, 0.9].
        let v = &tsdfs[0].1;
        let inside: Vec<[usize; 3]> = (0..64)
            .flat_map(|i| (0..64).flat_map(move |j| (0..64).map(move |k| [i, j, k])))
            .filter(|&[i, j, k]| v.get(i, j, k) < 0.0)
            .collect();
        let ext = |a: usize| {
            let lo = inside.iter().map(|p| p[a]).min().unwrap();
            let hi = inside.iter().map(|p| p[a]).max().unwrap();
            (lo, hi)
        };
        println!(
            "chair 1 TSDF inside cells per axis (x, y, z): {:?} {:?} {:?}, {} chairs' TSDFs in {:.2} s",
            ext(0),
            ext(1),
            ext(2),
            tsdfs.len(),
            start.elapsed().as_secs_f64()
        );
    }
}
