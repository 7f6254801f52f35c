//! STL reader, ASCII and binary.
//!
//! A binary STL is an 80-byte header, a little-endian `u32` facet count and 50 bytes per facet
//! (normal, three corners, attribute word). ASCII files start with `solid`, but so do many
//! binary headers, so the format is decided by size first: a file of exactly
//! `84 + 50 * count` bytes is binary; otherwise a file starting with `solid` whose first bytes
//! are text is ASCII; anything else is a binary file of the wrong size (truncated, reported as
//! such). Stored normals are ignored. Facet corners are welded by exact position.

use std::path::Path;

use glam::Vec3;

use super::{as_text, check_finite, fan, finish, numbered_lines, weld_exact};
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

const HEADER_BYTES: usize = 84;
const FACET_BYTES: usize = 50;

/// Parses an STL file's bytes.
pub(super) fn parse(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let expected = binary_size(data);
    if expected == Some(data.len() as u64) {
        return parse_binary(path, data);
    }
    if starts_with_solid(data) && looks_textual(data) {
        return parse_ascii(path, data);
    }
    match expected {
        None => Err(Error::import(
            path,
            format!(
                "not an STL file: {} bytes is too short for a binary STL (84-byte header) and it \
                 does not start with 'solid'",
                data.len()
            ),
        )),
        Some(size) if (data.len() as u64) < size => Err(Error::import(
            path,
            format!(
                "binary STL is truncated: its header announces {} facets ({size} bytes) but the \
                 file has only {} bytes",
                facet_count(data).unwrap_or(0),
                data.len()
            ),
        )),
        Some(size) => {
            tracing::warn!(
                path = %path.display(),
                extra_bytes = data.len() as u64 - size,
                "binary STL has trailing bytes after its facets; ignoring them"
            );
            parse_binary(path, data)
        }
    }
}

fn facet_count(data: &[u8]) -> Option<u32> {
    let bytes: [u8; 4] = data.get(80..84)?.try_into().ok()?;
    Some(u32::from_le_bytes(bytes))
}

/// The size a binary STL with this header must have, `None` when shorter than the header.
fn binary_size(data: &[u8]) -> Option<u64> {
    facet_count(data).map(|n| HEADER_BYTES as u64 + FACET_BYTES as u64 * u64::from(n))
}

fn starts_with_solid(data: &[u8]) -> bool {
    let start = data
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(data.len());
    data.get(start..start + 5)
        .is_some_and(|s| s.eq_ignore_ascii_case(b"solid"))
}

/// True when the first kilobyte has no control bytes other than whitespace (binary facet data
/// almost always contains zero bytes).
fn looks_textual(data: &[u8]) -> bool {
    data.iter()
        .take(1024)
        .all(|&b| b >= 0x20 || matches!(b, b'\t' | b'\n' | b'\r' | 0x0b | 0x0c))
}

#[inline]
fn le_f32(bytes: &[u8], offset: usize) -> f32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&bytes[offset..offset + 4]);
    f32::from_le_bytes(b)
}

fn parse_binary(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let count = facet_count(data).unwrap_or(0) as usize;
    let body = data.get(HEADER_BYTES..).unwrap_or_default();
    let mut positions = Vec::with_capacity(3 * count);
    for facet in body.chunks_exact(FACET_BYTES).take(count) {
        for corner in 0..3 {
            let o = 12 + 12 * corner;
            positions.push(Vec3::new(
                le_f32(facet, o),
                le_f32(facet, o + 4),
                le_f32(facet, o + 8),
            ));
        }
    }
    if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
        let p = positions[i];
        return Err(Error::import(
            path,
            format!(
                "facet {} corner {} has a non-finite coordinate ({}, {}, {})",
                i / 3,
                i % 3,
                p.x,
                p.y,
                p.z
            ),
        ));
    }
    let n = positions.len() as u32;
    let mut triangles: Vec<[u32; 3]> = (0..n / 3).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    let positions = weld_exact(&positions, &mut triangles);
    finish(path, positions, triangles)
}

fn parse_ascii(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let text = as_text(data);
    let mut positions: Vec<Vec3> = Vec::new();
    let mut triangles = Vec::new();
    let mut polygon: Vec<u32> = Vec::with_capacity(3);
    let mut facet_line: Option<usize> = None;
    let mut solid_line: Option<usize> = None;
    let err = |line: usize, reason: String| Error::import(path, format!("line {line}: {reason}"));
    for (line, content) in numbered_lines(&text) {
        let mut tokens = content.split_ascii_whitespace();
        let Some(keyword) = tokens.next() else {
            continue;
        };
        // Keywords are matched case-insensitively without allocating.
        const KEYWORDS: [&str; 7] = [
            "solid", "endsolid", "facet", "outer", "endloop", "vertex", "endfacet",
        ];
        let canonical = KEYWORDS
            .iter()
            .copied()
            .find(|k| k.eq_ignore_ascii_case(keyword))
            .unwrap_or("");
        match canonical {
            "solid" => {
                if let Some(open) = solid_line {
                    return Err(err(
                        line,
                        format!("'solid' inside the solid opened on line {open}"),
                    ));
                }
                solid_line = Some(line);
            }
            "endsolid" => {
                if let Some(open) = facet_line {
                    return Err(err(
                        line,
                        format!("'endsolid' inside the facet opened on line {open}"),
                    ));
                }
                solid_line = None;
            }
            "facet" => {
                if solid_line.is_none() {
                    return Err(err(line, "'facet' outside 'solid' ... 'endsolid'".into()));
                }
                if let Some(open) = facet_line {
                    return Err(err(
                        line,
                        format!("'facet' inside the facet opened on line {open}"),
                    ));
                }
                facet_line = Some(line);
                polygon.clear();
            }
            "outer" | "endloop" => {
                if facet_line.is_none() {
                    return Err(err(line, format!("'{keyword}' outside a facet")));
                }
            }
            "vertex" => {
                if facet_line.is_none() {
                    return Err(err(line, "'vertex' outside a facet".into()));
                }
                let mut xyz = [0f32; 3];
                for c in &mut xyz {
                    let token = tokens.next().unwrap_or("");
                    *c = token.parse().map_err(|_| {
                        err(
                            line,
                            format!("expected three numbers after 'vertex', found '{content}'"),
                        )
                    })?;
                }
                let p = Vec3::from(xyz);
                if !p.is_finite() {
                    return Err(err(
                        line,
                        format!(
                            "vertex {} has a non-finite coordinate ({}, {}, {})",
                            positions.len(),
                            p.x,
                            p.y,
                            p.z
                        ),
                    ));
                }
                polygon.push(positions.len() as u32);
                positions.push(p);
            }
            "endfacet" => {
                let Some(open) = facet_line.take() else {
                    return Err(err(line, "'endfacet' without 'facet'".into()));
                };
                if polygon.len() < 3 {
                    return Err(err(
                        line,
                        format!(
                            "the facet opened on line {open} has {} vertices (need at least 3)",
                            polygon.len()
                        ),
                    ));
                }
                fan(&polygon, &mut triangles);
            }
            _ => {
                return Err(err(
                    line,
                    format!("unexpected '{keyword}' in an ASCII STL file"),
                ));
            }
        }
    }
    if let Some(open) = facet_line {
        return Err(Error::import(
            path,
            format!("file ends early inside the facet opened on line {open}"),
        ));
    }
    if let Some(open) = solid_line {
        return Err(Error::import(
            path,
            format!("file ends early: no 'endsolid' for the 'solid' on line {open}"),
        ));
    }
    check_finite(path, &positions, "vertex")?;
    let positions = weld_exact(&positions, &mut triangles);
    finish(path, positions, triangles)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::*;

    pub(crate) fn binary_stl(header: &[u8; 80], tris: &[[Vec3; 3]]) -> Vec<u8> {
        let mut out = header.to_vec();
        out.extend_from_slice(&(tris.len() as u32).to_le_bytes());
        for t in tris {
            out.extend_from_slice(&[0u8; 12]);
            for p in t {
                for c in p.to_array() {
                    out.extend_from_slice(&c.to_le_bytes());
                }
            }
            out.extend_from_slice(&[0u8; 2]);
        }
        out
    }

    fn tetra() -> Vec<[Vec3; 3]> {
        let (a, b, c, d) = (Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z);
        vec![[a, c, b], [a, b, d], [a, d, c], [b, c, d]]
    }

    const ASCII: &str = "solid tetra\n\
        facet normal 0 0 -1\n outer loop\n  vertex 0 0 0\n  vertex 0 1 0\n  vertex 1 0 0\n endloop\nendfacet\n\
        facet normal 0 -1 0\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 0 1\n endloop\nendfacet\n\
        facet normal -1 0 0\r\n outer loop\r\n  vertex 0 0 0\r\n  vertex 0 0 1\r\n  vertex 0 1 0\r\n endloop\r\nendfacet\r\n\
        FACET NORMAL 1 1 1\n OUTER LOOP\n  VERTEX 1 0 0\n  VERTEX 0 1 0\n  VERTEX 0 0 1e0\n ENDLOOP\nENDFACET\n\
        endsolid tetra\n";

    #[test]
    fn ascii_stl_loads_and_welds() {
        let m = load_ok("tetra.stl", ASCII.as_bytes());
        assert_eq!(m.triangles.len(), 4);
        assert_eq!(m.positions.len(), 4);
        assert!(m.stats().watertight);
    }

    #[test]
    fn binary_stl_loads_even_with_solid_header() {
        let mut header = [b' '; 80];
        header[..11].copy_from_slice(b"solid tetra");
        let m = load_ok("tetra.stl", &binary_stl(&header, &tetra()));
        assert_eq!(m.triangles.len(), 4);
        assert_eq!(m.positions.len(), 4);
        assert!(m.stats().watertight);
        let m = load_ok("zeros.stl", &binary_stl(&[0; 80], &tetra()));
        assert_eq!(m.triangles.len(), 4);
    }

    #[test]
    fn degenerate_facets_are_kept() {
        let tris = vec![[Vec3::ZERO, Vec3::X, Vec3::X * 2.0]];
        let m = load_ok("flat.stl", &binary_stl(&[0; 80], &tris));
        assert_eq!(m.triangles.len(), 1);
        assert_eq!(m.stats().degenerate_faces, 1);
    }

    #[test]
    fn truncated_binary_stl_is_an_error() {
        let mut data = binary_stl(&[b'x'; 80], &tetra());
        data.truncate(data.len() - 20);
        let msg = load_err("cut.stl", &data);
        assert!(msg.contains("truncated"), "{msg}");
        // Also with a 'solid' header: binary bytes after it are not mistaken for text.
        let mut header = [b' '; 80];
        header[..5].copy_from_slice(b"solid");
        let mut data = binary_stl(&header, &tetra());
        data.truncate(data.len() - 1);
        let msg = load_err("cut2.stl", &data);
        assert!(msg.contains("truncated"), "{msg}");
        let msg = load_err("short.stl", b"\x00\x01\x02garbage");
        assert!(msg.contains("not an STL"), "{msg}");
    }

    #[test]
    fn zero_facet_binary_stl_is_empty() {
        let msg = load_err("none.stl", &binary_stl(&[0; 80], &[]));
        assert!(msg.contains("no triangles"), "{msg}");
    }

    #[test]
    fn nan_in_binary_stl_names_the_facet() {
        let mut tris = tetra();
        tris[2][1].y = f32::NAN;
        let msg = load_err("nan.stl", &binary_stl(&[0; 80], &tris));
        assert!(msg.contains("facet 2 corner 1"), "{msg}");
    }

    #[test]
    fn truncated_and_malformed_ascii_stl_name_the_line() {
        let cut = &ASCII[..ASCII
            .find("endloop\nendfacet\nfacet normal 0 -1")
            .unwrap_or(0)];
        let msg = load_err("cut.stl", cut.as_bytes());
        assert!(
            msg.contains("ends early") && msg.contains("line 2"),
            "{msg}"
        );
        let no_end = ASCII.replace("endsolid tetra\n", "");
        let msg = load_err("noend.stl", no_end.as_bytes());
        assert!(msg.contains("endsolid"), "{msg}");
        let bad = ASCII.replacen("vertex 0 1 0", "vertex 0 x 0", 1);
        let msg = load_err("bad.stl", bad.as_bytes());
        assert!(msg.contains("line 5"), "{msg}");
        let nan = ASCII.replacen("vertex 0 1 0", "vertex 0 nan 0", 1);
        let msg = load_err("nan.stl", nan.as_bytes());
        assert!(
            msg.contains("line 5") && msg.contains("non-finite"),
            "{msg}"
        );
        let two = "solid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\nendfacet\nendsolid a\n";
        let msg = load_err("two.stl", two.as_bytes());
        assert!(
            msg.contains("line 7") && msg.contains("2 vertices"),
            "{msg}"
        );
    }

    #[test]
    fn million_facet_binary_stl_is_fast() {
        let n = 1_000_000u32;
        let mut data = vec![0u8; 80];
        data.extend_from_slice(&n.to_le_bytes());
        // A strip-like soup: facet t has corners (t, 0, 0), (t + 1, 0, 0), (t, 1, 0).
        for t in 0..n {
            data.extend_from_slice(&[0u8; 12]);
            let f = t as f32;
            for c in [f, 0.0, 0.0, f + 1.0, 0.0, 0.0, f, 1.0, 0.0] {
                data.extend_from_slice(&c.to_le_bytes());
            }
            data.extend_from_slice(&[0u8; 2]);
        }
        let (_dir, path) = write_temp("big.stl", &data);
        let start = std::time::Instant::now();
        let m = match crate::geometry::import::load_mesh(&path) {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        };
        let secs = start.elapsed().as_secs_f64();
        println!(
            "1M-facet binary STL: {secs:.3} s, {} vertices",
            m.positions.len()
        );
        assert_eq!(m.triangles.len(), n as usize);
        assert!(m.positions.len() < 2_100_000);
        assert!(secs < 3.0, "took {secs} s");
    }
}
