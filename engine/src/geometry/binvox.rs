//! Reading and writing binvox voxel grids (<https://www.patrickmin.com/binvox/binvox.html>).
//!
//! # Format
//!
//! An ASCII header, `#binvox 1` (or `2`), `dim D H W`, optionally `translate tx ty tz` and
//! `scale s`, then `data`, followed by `(value, count)` byte pairs run-length encoding the
//! voxels (`count` in 1..=255; any non-zero value is occupied, version 2 allows values above
//! 1). The runs visit the voxels with **y fastest, then z, then x**: the file's flat index is
//! `x * (H * W) + z * W + y`, with `x < D`, `z < H`, `y < W`.
//!
//! # Axes
//!
//! [`VoxelGrid`] stores the grid transposed to the engine's x-major order
//! `occupied[(x * dims[1] + y) * dims[2] + z]`, `dims = [D, W, H]` (x, y, z extents), so its
//! axes are the axes of the mesh that was voxelised: voxel `(x, y, z)`'s centre is at
//! `translate + (idx + 0.5) / dim * scale` ([`VoxelGrid::voxel_center_world`]). For ShapeNet
//! this means **y is up**. Checked on the ShapeNet benches in `shared/data` (tests
//! `shapenet_bench_is_y_up` and `shapenet_bench_matches_its_obj`): the decoded y profile shows
//! a few leg voxels per layer at the bottom and a nearly full seat slab higher up, and the
//! occupied voxels' world bounds match the original OBJ's vertex bounds to within a voxel or
//! two on every axis (while the raw file order `x, z, y` would swap the y and z extents).

use std::path::Path;

use glam::Vec3;

use crate::error::{Error, Result};

/// Largest accepted extent along any axis.
pub const MAX_DIM: usize = 1024;

/// A boolean occupancy grid with the placement binvox records.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelGrid {
    /// Voxels along x, y and z.
    pub dims: [usize; 3],
    /// World position of the grid's minimum corner.
    pub translate: Vec3,
    /// World edge length of the whole grid (each axis spans `scale`).
    pub scale: f32,
    /// Occupancy, x-major: `occupied[(x * dims[1] + y) * dims[2] + z]`.
    pub occupied: Vec<bool>,
}

impl VoxelGrid {
    /// An empty grid of the given extents.
    pub fn new(dims: [usize; 3], translate: Vec3, scale: f32) -> Self {
        Self {
            dims,
            translate,
            scale,
            occupied: vec![false; dims[0] * dims[1] * dims[2]],
        }
    }

    /// The flat index of voxel `(x, y, z)`, `None` outside the grid.
    #[inline]
    pub fn index(&self, x: usize, y: usize, z: usize) -> Option<usize> {
        let [dx, dy, dz] = self.dims;
        (x < dx && y < dy && z < dz).then(|| (x * dy + y) * dz + z)
    }

    /// Whether voxel `(x, y, z)` is occupied (`false` outside the grid).
    #[inline]
    pub fn get(&self, x: usize, y: usize, z: usize) -> bool {
        self.index(x, y, z)
            .and_then(|i| self.occupied.get(i).copied())
            .unwrap_or(false)
    }

    /// Sets voxel `(x, y, z)`; ignored outside the grid.
    #[inline]
    pub fn set(&mut self, x: usize, y: usize, z: usize, value: bool) {
        if let Some(v) = self.index(x, y, z).and_then(|i| self.occupied.get_mut(i)) {
            *v = value;
        }
    }

    /// Number of occupied voxels.
    pub fn count(&self) -> usize {
        self.occupied.iter().filter(|&&v| v).count()
    }

    /// World-space edge lengths of one voxel (`scale / dim` per axis).
    pub fn voxel_size(&self) -> Vec3 {
        Vec3::splat(self.scale) / self.dims_vec()
    }

    /// World position of the centre of voxel `(x, y, z)`:
    /// `translate + (idx + 0.5) / dim * scale` per axis.
    pub fn voxel_center_world(&self, x: usize, y: usize, z: usize) -> Vec3 {
        let idx = Vec3::new(x as f32, y as f32, z as f32) + 0.5;
        self.translate + idx / self.dims_vec() * self.scale
    }

    /// Smallest and largest voxel coordinates that are occupied, `None` when none is.
    pub fn occupied_bounds(&self) -> Option<([usize; 3], [usize; 3])> {
        let mut bounds: Option<([usize; 3], [usize; 3])> = None;
        let [_, dy, dz] = self.dims;
        for (i, _) in self.occupied.iter().enumerate().filter(|(_, v)| **v) {
            let p = [i / (dy * dz), (i / dz) % dy, i % dz];
            bounds = Some(match bounds {
                None => (p, p),
                Some((lo, hi)) => (
                    [lo[0].min(p[0]), lo[1].min(p[1]), lo[2].min(p[2])],
                    [hi[0].max(p[0]), hi[1].max(p[1]), hi[2].max(p[2])],
                ),
            });
        }
        bounds
    }

    /// World-space box covered by the occupied voxels (outer faces, not centres).
    pub fn occupied_world_bounds(&self) -> Option<(Vec3, Vec3)> {
        let (lo, hi) = self.occupied_bounds()?;
        let half = 0.5 * self.voxel_size();
        Some((
            self.voxel_center_world(lo[0], lo[1], lo[2]) - half,
            self.voxel_center_world(hi[0], hi[1], hi[2]) + half,
        ))
    }

    fn dims_vec(&self) -> Vec3 {
        Vec3::new(
            self.dims[0] as f32,
            self.dims[1] as f32,
            self.dims[2] as f32,
        )
    }
}

/// Reads a `.binvox` file (see the module docs for the axis convention).
pub fn read_binvox(path: &Path) -> Result<VoxelGrid> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_binvox(path, &data)
}

/// Parses the bytes of a `.binvox` file (`path` names it in errors).
pub fn parse_binvox(path: &Path, data: &[u8]) -> Result<VoxelGrid> {
    let err = |reason: String| Error::import(path, reason);
    if data.is_empty() {
        return Err(err("file is empty".into()));
    }
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut raw_dims: Option<[usize; 3]> = None;
    let mut translate = Vec3::ZERO;
    let mut scale = 1.0f32;
    loop {
        let Some(nl) = data[pos..].iter().position(|&b| b == b'\n') else {
            return Err(err(
                "binvox header ends without a 'data' line (truncated or not a binvox file)".into(),
            ));
        };
        let line = String::from_utf8_lossy(&data[pos..pos + nl]);
        let line = line.trim();
        pos += nl + 1;
        line_no += 1;
        let bad = |what: &str| err(format!("line {line_no}: {what}, found '{line}'"));
        if line_no == 1 {
            match line.strip_prefix("#binvox").map(str::trim) {
                Some("1" | "2") => continue,
                Some(v) => return Err(bad(&format!("unsupported binvox version '{v}'"))),
                None => return Err(bad("not a binvox file (expected '#binvox 1')")),
            }
        }
        let mut words = line.split_ascii_whitespace();
        match words.next() {
            None => {}
            Some("data") => break,
            Some("dim") => {
                let mut d = [0usize; 3];
                for v in &mut d {
                    *v = words
                        .next()
                        .and_then(|w| w.parse().ok())
                        .ok_or_else(|| bad("expected 'dim <depth> <height> <width>'"))?;
                }
                if d.iter().any(|&v| v == 0 || v > MAX_DIM) {
                    return Err(bad(&format!("dimensions must be between 1 and {MAX_DIM}")));
                }
                raw_dims = Some(d);
            }
            Some("translate") => {
                let mut t = [0f32; 3];
                for v in &mut t {
                    *v = words
                        .next()
                        .and_then(|w| w.parse().ok())
                        .ok_or_else(|| bad("expected 'translate <x> <y> <z>'"))?;
                }
                translate = Vec3::from(t);
                if !translate.is_finite() {
                    return Err(bad("translate must be finite"));
                }
            }
            Some("scale") => {
                scale = words
                    .next()
                    .and_then(|w| w.parse().ok())
                    .ok_or_else(|| bad("expected 'scale <s>'"))?;
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(bad("scale must be a positive number"));
                }
            }
            Some(other) => return Err(bad(&format!("unknown header keyword '{other}'"))),
        }
    }
    let Some([d, h, w]) = raw_dims else {
        return Err(err("binvox header has no 'dim' line".into()));
    };
    let total = d * h * w;

    // Decode the runs in file order (x, z, y with y fastest).
    let body = &data[pos..];
    let min_bytes = 2 * total.div_ceil(255);
    if body.len() < min_bytes {
        return Err(err(format!(
            "voxel data is truncated: {} bytes of runs cannot cover the {total} voxels of a              {d}x{h}x{w} grid (at least {min_bytes} bytes are needed)",
            body.len()
        )));
    }
    let mut raw = vec![false; total];
    let mut filled = 0usize;
    let mut pairs = body.chunks_exact(2);
    for (k, pair) in pairs.by_ref().enumerate() {
        let (value, count) = (pair[0], pair[1] as usize);
        if filled + count > total {
            return Err(err(format!(
                "run-length data overflows the grid: the run at byte {} goes past the {total} \
                 voxels of a {d}x{h}x{w} grid",
                pos + 2 * k
            )));
        }
        if value != 0 {
            raw[filled..filled + count].fill(true);
        }
        filled += count;
        if filled == total {
            break;
        }
    }
    if filled < total {
        return Err(err(format!(
            "voxel data is truncated: the runs cover {filled} of {total} voxels"
        )));
    }
    let consumed = body.len() - pairs.remainder().len() - 2 * pairs.len();
    if consumed < body.len() {
        return Err(err(format!(
            "run-length data overflows the grid: {} bytes follow the last of the {total} voxels",
            body.len() - consumed
        )));
    }

    // Transpose to x-major (x, y, z).
    let dims = [d, w, h];
    let mut occupied = vec![false; total];
    for x in 0..d {
        for z in 0..h {
            let row = &raw[(x * h + z) * w..(x * h + z + 1) * w];
            for (y, &v) in row.iter().enumerate() {
                occupied[(x * w + y) * h + z] = v;
            }
        }
    }
    Ok(VoxelGrid {
        dims,
        translate,
        scale,
        occupied,
    })
}

/// Writes `grid` as a version-1 binvox file (the inverse of [`read_binvox`]).
pub fn write_binvox(grid: &VoxelGrid, path: &Path) -> Result<()> {
    let [dx, dy, dz] = grid.dims;
    if grid.occupied.len() != dx * dy * dz {
        return Err(Error::Invalid(format!(
            "voxel grid has {} values for dims {:?}",
            grid.occupied.len(),
            grid.dims
        )));
    }
    let t = grid.translate;
    let mut out = format!(
        "#binvox 1\ndim {dx} {dz} {dy}\ntranslate {} {} {}\nscale {}\ndata\n",
        t.x, t.y, t.z, grid.scale
    )
    .into_bytes();
    let mut run: Option<(bool, u8)> = None;
    for x in 0..dx {
        for z in 0..dz {
            for y in 0..dy {
                let v = grid.occupied[(x * dy + y) * dz + z];
                run = match run {
                    Some((value, count)) if value == v && count < u8::MAX => {
                        Some((value, count + 1))
                    }
                    Some((value, count)) => {
                        out.extend_from_slice(&[u8::from(value), count]);
                        Some((v, 1))
                    }
                    None => Some((v, 1)),
                };
            }
        }
    }
    if let Some((value, count)) = run {
        out.extend_from_slice(&[u8::from(value), count]);
    }
    std::fs::write(path, out).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    const DATA_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data");

    fn data_dir(sub: &str) -> Option<std::path::PathBuf> {
        let dir = Path::new(DATA_DIR).join(sub);
        if dir.is_dir() {
            return Some(dir);
        }
        assert!(
            std::env::var_os("CNS_REQUIRE_DATA").is_none(),
            "CNS_REQUIRE_DATA is set but {} does not exist",
            dir.display()
        );
        println!("skipped: ../shared/data not found ({})", dir.display());
        None
    }

    fn write(name: &str, data: &[u8]) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(name);
        std::fs::write(&path, data).expect("write");
        (dir, path)
    }

    fn read_err(name: &str, data: &[u8]) -> String {
        let (_dir, path) = write(name, data);
        let msg = read_binvox(&path).expect_err("should fail").to_string();
        assert!(msg.contains(name), "{msg}");
        msg
    }

    #[test]
    fn file_order_is_x_then_z_then_y_fastest() {
        // dim D H W = 2 3 4: x < 2, z < 3, y < 4; one occupied voxel at file index
        // x * 12 + z * 4 + y with (x, y, z) = (1, 2, 0) -> 14.
        let mut data = b"#binvox 1\ndim 2 3 4\ntranslate 1 2 3\nscale 2\ndata\n".to_vec();
        data.extend_from_slice(&[0, 14, 1, 1, 0, 9]);
        let (_dir, path) = write("one.binvox", &data);
        let g = read_binvox(&path).expect("read");
        assert_eq!(g.dims, [2, 4, 3]);
        assert_eq!(g.count(), 1);
        assert!(g.get(1, 2, 0));
        assert!(!g.get(1, 0, 2) && !g.get(5, 0, 0));
        assert_eq!(g.translate, Vec3::new(1.0, 2.0, 3.0));
        let c = g.voxel_center_world(1, 2, 0);
        assert!(
            (c - Vec3::new(
                1.0 + 1.5 / 2.0 * 2.0,
                2.0 + 2.5 / 4.0 * 2.0,
                3.0 + 0.5 / 3.0 * 2.0
            ))
            .length()
                < 1e-6
        );
    }

    #[test]
    fn write_then_read_round_trips() {
        let mut g = VoxelGrid::new([5, 7, 300], Vec3::new(-0.5, 0.25, 1.0), 0.75);
        let mut state = 12345u32;
        for i in 0..g.occupied.len() {
            state = state.wrapping_mul(1_103_515_245).wrapping_add(12345);
            g.occupied[i] = (state >> 16).is_multiple_of(3) || (i / 1000).is_multiple_of(2);
        }
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("rt.binvox");
        write_binvox(&g, &path).expect("write");
        let back = read_binvox(&path).expect("read");
        assert_eq!(back, g);
        let empty = VoxelGrid::new([1, 1, 1], Vec3::ZERO, 1.0);
        write_binvox(&empty, &path).expect("write");
        assert_eq!(read_binvox(&path).expect("read"), empty);
    }

    #[test]
    fn header_errors() {
        let msg = read_err("magic.binvox", b"#voxbin 1\ndim 1 1 1\ndata\n\x01\x01");
        assert!(msg.contains("not a binvox"), "{msg}");
        let msg = read_err("ver.binvox", b"#binvox 3\ndim 1 1 1\ndata\n\x01\x01");
        assert!(msg.contains("version"), "{msg}");
        let msg = read_err("dim0.binvox", b"#binvox 1\ndim 0 1 1\ndata\n");
        assert!(
            msg.contains("line 2") && msg.contains("between 1 and 1024"),
            "{msg}"
        );
        let msg = read_err("big.binvox", b"#binvox 1\ndim 2048 2048 2048\ndata\n");
        assert!(msg.contains("between 1 and 1024"), "{msg}");
        let msg = read_err("neg.binvox", b"#binvox 1\ndim -1 4 4\ndata\n");
        assert!(msg.contains("line 2"), "{msg}");
        let msg = read_err("nodim.binvox", b"#binvox 1\nscale 1\ndata\n\x00\x01");
        assert!(msg.contains("no 'dim'"), "{msg}");
        let msg = read_err(
            "kw.binvox",
            b"#binvox 1\ndim 1 1 1\nrotate 3\ndata\n\x00\x01",
        );
        assert!(msg.contains("line 3") && msg.contains("rotate"), "{msg}");
        let msg = read_err(
            "scale.binvox",
            b"#binvox 1\ndim 1 1 1\nscale -2\ndata\n\x00\x01",
        );
        assert!(msg.contains("scale"), "{msg}");
        let msg = read_err("nodata.binvox", b"#binvox 1\ndim 1 1 1\n");
        assert!(msg.contains("'data'"), "{msg}");
        let msg = read_err("empty.binvox", b"");
        assert!(msg.contains("empty"), "{msg}");
    }

    #[test]
    fn run_length_errors() {
        let hdr = b"#binvox 1\ndim 2 2 2\ndata\n".to_vec();
        let with = |runs: &[u8]| {
            let mut d = hdr.clone();
            d.extend_from_slice(runs);
            d
        };
        let msg = read_err("short.binvox", &with(&[1, 3, 0, 4]));
        assert!(msg.contains("truncated") && msg.contains("7 of 8"), "{msg}");
        let msg = read_err("odd.binvox", &with(&[1, 3, 0, 4, 1]));
        assert!(msg.contains("truncated"), "{msg}");
        let msg = read_err("over.binvox", &with(&[1, 3, 0, 6]));
        assert!(msg.contains("overflows"), "{msg}");
        let msg = read_err("extra.binvox", &with(&[1, 8, 0, 1]));
        assert!(
            msg.contains("overflows") && msg.contains("2 bytes"),
            "{msg}"
        );
        let msg = read_err("none.binvox", &hdr);
        assert!(msg.contains("truncated"), "{msg}");
        let (_dir, path) = write("ok.binvox", &with(&[1, 3, 0, 0, 2, 5]));
        assert_eq!(
            read_binvox(&path)
                .expect("zero-length runs are harmless")
                .count(),
            8
        );
    }

    /// Per-axis occupancy profile of a grid: occupied voxels in each layer along `axis`.
    fn profile(g: &VoxelGrid, axis: usize) -> Vec<usize> {
        let mut p = vec![0; g.dims[axis]];
        for x in 0..g.dims[0] {
            for y in 0..g.dims[1] {
                for z in 0..g.dims[2] {
                    if g.get(x, y, z) {
                        p[[x, y, z][axis]] += 1;
                    }
                }
            }
        }
        p
    }

    fn bench_files(n: usize) -> Vec<std::path::PathBuf> {
        let Some(dir) = data_dir("shapenet-bench") else {
            return Vec::new();
        };
        let mut paths: Vec<_> = std::fs::read_dir(dir)
            .expect("read_dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "binvox"))
            .collect();
        paths.sort();
        let step = (paths.len() / n.max(1)).max(1);
        paths.into_iter().step_by(step).take(n).collect()
    }

    /// Prints per-axis extents and layer profiles; Y up means the lowest y layers hold only
    /// the legs and some layer above them (the seat) is much fuller than the bottom.
    #[test]
    fn shapenet_bench_is_y_up() {
        let files = bench_files(40);
        if files.is_empty() {
            return;
        }
        // Benches: wider (x) than tall; the lowest layer along "up" holds only the leg
        // contacts, and a much fuller layer (the seat) lies above it. Count how often each
        // candidate axis looks like "up" this way.
        let mut looks_up = [0usize; 3];
        for path in &files {
            let g = read_binvox(path).expect("read");
            let (lo, hi) = g.occupied_bounds().expect("occupied");
            let extent = [0, 1, 2].map(|a| hi[a] - lo[a] + 1);
            let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            for axis in 0..3 {
                let p = profile(&g, axis);
                let bottom = p[lo[axis]];
                let peak = p.iter().copied().max().unwrap_or(0);
                if path == &files[0] {
                    let shown: Vec<usize> =
                        p[lo[axis]..=hi[axis]].iter().step_by(4).copied().collect();
                    println!(
                        "{name} axis {axis}: extent {} voxels, every 4th layer from the \
                         bottom {shown:?}",
                        extent[axis]
                    );
                }
                if extent[0] >= extent[axis] && peak >= 3 * bottom.max(1) {
                    looks_up[axis] += 1;
                }
            }
        }
        println!(
            "of {} benches, axis x/y/z looks like 'up' for {looks_up:?}",
            files.len()
        );
        assert!(looks_up[1] * 10 >= files.len() * 8, "{looks_up:?}");
        assert!(looks_up[1] > looks_up[2], "{looks_up:?}");
    }

    /// The OBJ's vertex bounds and the binvox's occupied world bounds agree per axis.
    #[test]
    fn shapenet_bench_matches_its_obj() {
        let Some(obj_dir) = data_dir("shapenet-bench-obj") else {
            return;
        };
        let Some(vox_dir) = data_dir("shapenet-bench") else {
            return;
        };
        let mut objs: Vec<_> = std::fs::read_dir(obj_dir)
            .expect("read_dir")
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "obj"))
            .collect();
        objs.sort();
        assert!(!objs.is_empty());
        let mut worst = Vec3::ZERO;
        let mut worst_swapped = 0f32;
        for obj in &objs {
            let stem = obj.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            let vox = vox_dir.join(format!("{stem}.binvox"));
            let g = read_binvox(&vox).expect("binvox");
            let mesh = crate::geometry::import::load_mesh(obj).expect("obj");
            let (mlo, mhi) = mesh.bounds().expect("bounds");
            let (vlo, vhi) = g.occupied_world_bounds().expect("occupied");
            let voxel = g.voxel_size();
            let err = (mlo - vlo).abs().max((mhi - vhi).abs()) / voxel;
            // What the raw file order (y and z swapped) would give.
            let swap = |v: Vec3| Vec3::new(v.x, v.z, v.y);
            let raw_lo = g.translate + swap(vlo - g.translate);
            let raw_hi = g.translate + swap(vhi - g.translate);
            let err_swapped = (mlo - raw_lo).abs().max((mhi - raw_hi).abs()) / voxel;
            println!(
                "{stem}: mesh {mlo:.3}..{mhi:.3}, voxels {vlo:.3}..{vhi:.3}, error in voxels \
                 {err:.2} (y/z swapped: {err_swapped:.2})"
            );
            worst = worst.max(err);
            worst_swapped = worst_swapped.max(err_swapped.max_element());
            assert!(err.max_element() <= 2.0, "{stem}: {err}");
        }
        println!(
            "{} benches: worst per-axis error {worst:.2} voxels; with y and z swapped (the raw \
             file order) the worst error would be {worst_swapped:.2} voxels",
            objs.len()
        );
        // The check discriminates: the raw order does not fit.
        assert!(worst_swapped > 5.0, "{worst_swapped}");
    }

    /// Every bench file decodes (slow: run with `--ignored`).
    #[test]
    #[ignore = "reads all 1713 bench files"]
    fn all_shapenet_benches_decode() {
        let files = bench_files(usize::MAX);
        let mut total = 0;
        for path in &files {
            let g = read_binvox(path).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(g.dims, [128, 128, 128]);
            assert!(g.count() > 0, "{}", path.display());
            total += 1;
        }
        println!("{total} files decoded");
    }
}
