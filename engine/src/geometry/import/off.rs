//! OFF (Object File Format) reader, ASCII.
//!
//! Layout: an optional header keyword (`OFF`, or with the Geomview prefixes `ST`, `C`, `N`,
//! e.g. `COFF`, `NOFF`, `CNOFF`, `STCOFF`), then `vertices faces [edges]` (possibly on the
//! header line), one vertex per line (`x y z` followed by anything the prefixes add: normals,
//! colours, texture coordinates, all ignored), one face per line (`n i_1 .. i_n` optionally
//! followed by a colour, ignored). `#` starts a comment anywhere on a line. Polygons are
//! fan-triangulated; faces with fewer than three vertices are skipped. The 4D / nD (`4OFF`,
//! `nOFF`) and binary variants are refused.

use std::path::Path;

use glam::Vec3;

use super::{as_text, fan, finish, numbered_lines};
use crate::error::{Error, Result};
use crate::geometry::mesh::TriMesh;

/// Parses an OFF file's bytes.
pub(super) fn parse(path: &Path, data: &[u8]) -> Result<TriMesh> {
    let text = as_text(data);
    let err = |line: usize, reason: String| Error::import(path, format!("line {line}: {reason}"));
    // Non-empty lines with comments removed.
    let mut lines = numbered_lines(&text).filter_map(|(n, l)| {
        let l = l.split('#').next().unwrap_or("").trim();
        (!l.is_empty()).then_some((n, l))
    });

    let Some((header_line, header)) = lines.next() else {
        return Err(Error::import(
            path,
            "file has no OFF header (only comments or blanks)",
        ));
    };
    let mut tokens = header.split_ascii_whitespace();
    let first = tokens.next().unwrap_or("");
    let counts_line = if first.parse::<u64>().is_ok() {
        // No keyword: the first line holds the counts.
        (header_line, header)
    } else {
        check_keyword(first).map_err(|reason| err(header_line, reason))?;
        let rest: Vec<&str> = tokens.collect();
        if rest
            .first()
            .is_some_and(|t| t.eq_ignore_ascii_case("binary"))
        {
            return Err(err(header_line, "binary OFF is not supported".into()));
        }
        if rest.is_empty() {
            lines.next().ok_or_else(|| {
                Error::import(
                    path,
                    "file ends early: no vertex/face counts after the header",
                )
            })?
        } else {
            // Counts on the header line: "OFF 8 6 0" (the line is trimmed, so the keyword
            // starts it).
            (header_line, header.get(first.len()..).unwrap_or(""))
        }
    };
    let (line, counts) = counts_line;
    let mut numbers = counts.split_ascii_whitespace().map(str::parse::<u64>);
    let (Some(Ok(vertex_count)), Some(Ok(face_count))) = (numbers.next(), numbers.next()) else {
        return Err(err(
            line,
            format!("expected 'vertices faces edges' counts, found '{counts}'"),
        ));
    };
    let (vertex_count, face_count) = (vertex_count as usize, face_count as usize);
    let capacity_cap = data.len() / 6 + 1;

    let mut positions = Vec::with_capacity(vertex_count.min(capacity_cap));
    for v in 0..vertex_count {
        let Some((line, content)) = lines.next() else {
            return Err(Error::import(
                path,
                format!(
                    "file ends early: the header announces {vertex_count} vertices but only {v} \
                     are present"
                ),
            ));
        };
        let mut xyz = [0f32; 3];
        let mut tokens = content.split_ascii_whitespace();
        for c in &mut xyz {
            *c = tokens.next().and_then(|t| t.parse().ok()).ok_or_else(|| {
                err(
                    line,
                    format!("vertex {v}: expected three numbers, found '{content}'"),
                )
            })?;
        }
        let p = Vec3::from(xyz);
        if !p.is_finite() {
            return Err(err(
                line,
                format!(
                    "vertex {v} has a non-finite coordinate ({}, {}, {})",
                    p.x, p.y, p.z
                ),
            ));
        }
        positions.push(p);
    }

    let mut triangles = Vec::with_capacity(face_count.min(capacity_cap));
    let mut polygon: Vec<u32> = Vec::new();
    let mut skipped = 0usize;
    for f in 0..face_count {
        let Some((line, content)) = lines.next() else {
            return Err(Error::import(
                path,
                format!(
                    "file ends early: the header announces {face_count} faces but only {f} are \
                     present"
                ),
            ));
        };
        let mut tokens = content.split_ascii_whitespace();
        let n: usize = tokens.next().and_then(|t| t.parse().ok()).ok_or_else(|| {
            err(
                line,
                format!("face {f}: expected a vertex count, found '{content}'"),
            )
        })?;
        polygon.clear();
        for _ in 0..n {
            let index: i64 = tokens.next().and_then(|t| t.parse().ok()).ok_or_else(|| {
                err(
                    line,
                    format!("face {f}: expected {n} vertex indices, found '{content}'"),
                )
            })?;
            if index < 0 || index as u64 >= positions.len() as u64 {
                return Err(err(
                    line,
                    format!(
                        "face {f} refers to vertex {index}, out of range (the file has {} \
                         vertices)",
                        positions.len()
                    ),
                ));
            }
            polygon.push(index as u32);
        }
        if n < 3 {
            skipped += 1;
            continue;
        }
        fan(&polygon, &mut triangles);
    }
    if skipped > 0 {
        tracing::warn!(path = %path.display(), skipped, "skipped OFF faces with fewer than 3 vertices");
    }
    finish(path, positions, triangles)
}

/// Accepts `[ST][C][N]OFF`; refuses the 4D / nD variants with a reason.
fn check_keyword(keyword: &str) -> std::result::Result<(), String> {
    let Some(prefix) = keyword.strip_suffix("OFF") else {
        return Err(format!("expected an OFF header, found '{keyword}'"));
    };
    let mut rest = prefix;
    for part in ["ST", "C", "N"] {
        rest = rest.strip_prefix(part).unwrap_or(rest);
    }
    match rest {
        "" => Ok(()),
        "4" | "n" | "4n" => Err(format!(
            "'{keyword}': 4D / n-dimensional OFF is not supported"
        )),
        _ => Err(format!("expected an OFF header, found '{keyword}'")),
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::*;

    const CUBE_QUADS: &str = "OFF\n# a cube of quads\n8 6 12\n\
        0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n\
        4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 1 2 6 5\n4 2 3 7 6\n4 3 0 4 7\n";

    #[test]
    fn quads_are_triangulated_into_a_closed_cube() {
        let m = load_ok("cube.off", CUBE_QUADS.as_bytes());
        assert_eq!(m.positions.len(), 8);
        assert_eq!(m.triangles.len(), 12);
        assert!(m.stats().watertight);
    }

    #[test]
    fn coff_with_comments_and_face_colours() {
        let text = "# leading comment\n\nCOFF\n4 2 0\n\
            0 0 0 255 0 0 255 # red\n1 0 0 0 255 0 255\n1 1 0 0 0 255 255#blue\n0 1 0 1 1 1 1\n\
            3 0 1 2 0.9 0 0\n3 0 2 3 # no colour\n";
        let m = load_ok("c.off", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.positions[2], Vec3::new(1.0, 1.0, 0.0));
    }

    #[test]
    fn noff_counts_on_header_line_and_pentagon() {
        let text = "NOFF 5 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n2 1 0 0 0 1\n1 2 0 0 0 1\n0 1 0 0 0 1\n\
            5 0 1 2 3 4\n";
        let m = load_ok("p.off", text.as_bytes());
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 3, 4]]);
        let no_keyword = "3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
        assert_eq!(load_ok("k.off", no_keyword.as_bytes()).triangles.len(), 1);
    }

    #[test]
    fn errors_name_line_face_and_vertex() {
        let msg = load_err("bad.off", b"OFX\n3 1 0\n");
        assert!(msg.contains("line 1") && msg.contains("OFX"), "{msg}");
        let msg = load_err("4d.off", b"4OFF\n3 1 0\n");
        assert!(msg.contains("not supported"), "{msg}");
        let msg = load_err("counts.off", b"OFF\nthree 1 0\n");
        assert!(msg.contains("line 2"), "{msg}");
        let msg = load_err(
            "range.off",
            b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 3\n",
        );
        assert!(msg.contains("line 7") && msg.contains("face 1") && msg.contains("vertex 3"));
        let msg = load_err("neg.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n");
        assert!(msg.contains("face 0"), "{msg}");
        let msg = load_err("nan.off", b"OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n");
        assert!(msg.contains("vertex 1") && msg.contains("line 4"), "{msg}");
        let msg = load_err("inf.off", b"OFF\n3 1 0\n0 0 0\n1 1e39 0\n0 1 0\n3 0 1 2\n");
        assert!(
            msg.contains("vertex 1") && msg.contains("non-finite"),
            "{msg}"
        );
        let msg = load_err("num.off", b"OFF\n3 1 0\n0 0 0\n1 0,5 0\n0 1 0\n3 0 1 2\n");
        assert!(msg.contains("line 4"), "{msg}");
        let msg = load_err("short.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1\n3 0 1 2\n");
        assert!(msg.contains("line 5"), "{msg}");
        // A missing vertex line makes the first face line a vertex; the faces then run out.
        let msg = load_err("few.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n3 0 1 2\n");
        assert!(msg.contains("ends early"), "{msg}");
    }

    #[test]
    fn truncated_and_empty_off() {
        let msg = load_err("cut.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n");
        assert!(
            msg.contains("ends early") && msg.contains("3 vertices"),
            "{msg}"
        );
        let msg = load_err("cutf.off", b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
        assert!(
            msg.contains("ends early") && msg.contains("2 faces"),
            "{msg}"
        );
        let msg = load_err("hdr.off", b"OFF\n");
        assert!(msg.contains("ends early"), "{msg}");
        let msg = load_err("comments.off", b"# nothing\n\n");
        assert!(msg.contains("no OFF header"), "{msg}");
        let msg = load_err("nofaces.off", b"OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n");
        assert!(msg.contains("no triangles"), "{msg}");
    }

    #[test]
    fn degenerate_triangles_are_kept() {
        let m = load_ok(
            "deg.off",
            b"OFF\n3 2 0\n0 0 0\n1 0 0\n2 0 0\n3 0 1 2\n3 0 0 0\n",
        );
        assert_eq!(m.triangles.len(), 2);
    }

    #[test]
    fn million_face_ascii_off_is_reasonably_fast() {
        use std::fmt::Write;
        let (nv, nf) = (500_000usize, 1_000_000usize);
        let mut text = format!("OFF\n{nv} {nf} 0\n");
        for v in 0..nv {
            let _ = writeln!(text, "{} {} 0.{}", v as f32 * 0.001, v % 7, v % 1000);
        }
        for f in 0..nf {
            let _ = writeln!(text, "3 {} {} {}", f % nv, (f + 1) % nv, (f + 2) % nv);
        }
        let (_dir, path) = write_temp("big.off", text.as_bytes());
        let start = std::time::Instant::now();
        let m = match crate::geometry::import::load_mesh(&path) {
            Ok(m) => m,
            Err(e) => panic!("{e}"),
        };
        let secs = start.elapsed().as_secs_f64();
        println!(
            "1M-face ASCII OFF ({} MB): {secs:.3} s",
            text.len() / 1_000_000
        );
        assert_eq!(m.triangles.len(), nf);
        assert!(secs < 5.0, "took {secs} s");
    }
}
