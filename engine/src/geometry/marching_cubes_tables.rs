//! The marching cubes case table, derived from first principles instead of typed in.
//!
//! For each of the 256 sign configurations of a cube the table lists triangles whose corners
//! are cube edges (a vertex sits on every edge whose end points differ in sign). It is built
//! in three steps:
//!
//! 1. **Face segments.** On each of the six faces, walked counter-clockwise as seen from
//!    outside the cube, the contour runs from an edge where the walk enters the inside
//!    (`+ -> -`) to the next edge where it leaves (`- -> +`). An ambiguous face (signs
//!    alternating `+ - + -`) is resolved by the face's signs alone: the two inside corners are
//!    joined across the face and the outside corners are cut off. Both cubes sharing a face see
//!    the same four signs, so they draw the same segments, in opposite directions.
//! 2. **Loops.** Every crossed cube edge lies on two faces; on one it is an "enter" and on the
//!    other a "leave" edge, so it starts exactly one segment and ends exactly one. Following
//!    the segments therefore splits the crossed edges into closed loops, each oriented
//!    counter-clockwise seen from the outside (positive) side.
//! 3. **Triangulation.** Each loop is triangulated without new vertices, keeping its
//!    orientation. A diagonal between two vertices whose edges lie on one common face is also
//!    an edge the neighbouring cube could draw; such diagonals are allowed only on the cube's
//!    three high faces (`x = 1`, `y = 1`, `z = 1`), so two cubes never both draw one. Among the
//!    allowed triangulations the one whose worst triangle (on edge midpoints) is best is taken.
//!
//! Hence every mesh edge is either a face segment (drawn once by each cube sharing the face, in
//! opposite directions) or a diagonal inside one cube's loop (used by two of its triangles, in
//! opposite directions): the surface is closed and consistently oriented. The tests below check
//! this exhaustively for all cases and all pairs of face-adjacent cases.

use std::sync::OnceLock;

/// Most triangles any case produces (asserted when the table is built).
pub(super) const MAX_TRIANGLES: usize = 12;

/// The triangles of one sign configuration, as cube edge indices, counter-clockwise seen from
/// the outside (positive) side.
#[derive(Clone, Copy, Debug)]
pub(super) struct Case {
    /// Number of valid entries in `triangles`.
    pub(super) len: u8,
    /// Triangles as edge indices; only the first `len` are used.
    pub(super) triangles: [[u8; 3]; MAX_TRIANGLES],
}

impl Case {
    /// The valid triangles.
    pub(super) fn triangles(&self) -> &[[u8; 3]] {
        &self.triangles[..usize::from(self.len)]
    }
}

/// Corner `c` of the unit cube: bit 0 is x, bit 1 is y, bit 2 is z.
pub(super) fn corner_offset(c: usize) -> [usize; 3] {
    [c & 1, (c >> 1) & 1, (c >> 2) & 1]
}

/// Cube edge `e` (0..12): `(axis, corner at its low end)`.
///
/// Edges `4 * axis + o` run along `axis`; `o` enumerates the other two coordinates, lower axis
/// in bit 0.
pub(super) fn edge(e: usize) -> (usize, usize) {
    let axis = e / 4;
    let o = e % 4;
    let (u, v) = match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    };
    let corner = ((o & 1) << u) | (((o >> 1) & 1) << v);
    (axis, corner)
}

/// The cube edge between corners `a` and `b` (which must differ in exactly one bit).
fn edge_between(a: usize, b: usize) -> usize {
    let diff = a ^ b;
    debug_assert!(diff.is_power_of_two() && diff < 8);
    let axis = diff.trailing_zeros() as usize;
    let low = a & b;
    (0..12)
        .find(|&e| edge(e) == (axis, low))
        .unwrap_or_else(|| unreachable!("every corner pair on an axis has an edge"))
}

/// The corners of face `(axis, side)` counter-clockwise as seen from outside the cube.
fn face_corners(axis: usize, side: usize) -> [usize; 4] {
    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
    let at = |a: usize, b: usize| (side << axis) | (a << u) | (b << v);
    if side == 1 {
        [at(0, 0), at(1, 0), at(1, 1), at(0, 1)]
    } else {
        [at(0, 0), at(0, 1), at(1, 1), at(1, 0)]
    }
}

/// Whether cube edge `e` lies on face `(axis, side)`.
fn edge_on_face(e: usize, axis: usize, side: usize) -> bool {
    let (ea, corner) = edge(e);
    ea != axis && (corner >> axis) & 1 == side
}

/// The face both edges lie on, if any (two distinct edges share at most one face).
pub(super) fn common_face(a: usize, b: usize) -> Option<(usize, usize)> {
    (0..3)
        .flat_map(|axis| (0..2).map(move |side| (axis, side)))
        .find(|&(axis, side)| edge_on_face(a, axis, side) && edge_on_face(b, axis, side))
}

/// Directed contour segments `(from_edge, to_edge)` on face `(axis, side)` for `case`
/// (bit `c` set = corner `c` inside).
pub(super) fn face_segments(case: usize, axis: usize, side: usize) -> Vec<(usize, usize)> {
    let f = face_corners(axis, side);
    let inside = |i: usize| (case >> f[i % 4]) & 1 == 1;
    // Edge i of the walk goes from f[i] to f[i + 1].
    let walk_edge = |i: usize| edge_between(f[i % 4], f[(i + 1) % 4]);
    let enters: Vec<usize> = (0..4).filter(|&i| !inside(i) && inside(i + 1)).collect();
    match enters.len() {
        0 => Vec::new(),
        1 => {
            let i = enters[0];
            // The walk stays inside until it leaves at the next out-going edge.
            let leave = (1..4)
                .map(|d| i + d)
                .find(|&j| inside(j) && !inside(j + 1))
                .unwrap_or_else(|| unreachable!("a face entered once is left once"));
            vec![(walk_edge(i), walk_edge(leave))]
        }
        _ => {
            // Ambiguous face: join the inside corners, cut off each outside corner `i`
            // (entered on walk edge i, left on walk edge i - 1).
            (0..4)
                .filter(|&i| !inside(i))
                .map(|i| (walk_edge(i), walk_edge(i + 3)))
                .collect()
        }
    }
}

/// The closed contour loops of `case`, each a list of cube edges in order.
pub(super) fn loops(case: usize) -> Vec<Vec<usize>> {
    let mut next = [usize::MAX; 12];
    for axis in 0..3 {
        for side in 0..2 {
            for (from, to) in face_segments(case, axis, side) {
                debug_assert_eq!(next[from], usize::MAX, "edge starts two segments");
                next[from] = to;
            }
        }
    }
    let mut visited = [false; 12];
    let mut result = Vec::new();
    for start in 0..12 {
        if next[start] == usize::MAX || visited[start] {
            continue;
        }
        let mut ring = Vec::new();
        let mut e = start;
        while !visited[e] {
            visited[e] = true;
            ring.push(e);
            e = next[e];
        }
        debug_assert_eq!(e, start, "contour segments must close into loops");
        result.push(ring);
    }
    result
}

/// Midpoint of cube edge `e` in unit cube coordinates.
fn edge_midpoint(e: usize) -> [f64; 3] {
    let (axis, corner) = edge(e);
    let mut p = corner_offset(corner).map(|c| c as f64);
    p[axis] += 0.5;
    p
}

/// Shape quality in [0, 1] of the triangle on the midpoints of three edges (1 = equilateral).
fn quality(a: usize, b: usize, c: usize) -> f64 {
    let [pa, pb, pc] = [a, b, c].map(edge_midpoint);
    let sub = |p: [f64; 3], q: [f64; 3]| [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
    let dot = |p: [f64; 3], q: [f64; 3]| p[0] * q[0] + p[1] * q[1] + p[2] * q[2];
    let (u, v, w) = (sub(pb, pa), sub(pc, pa), sub(pc, pb));
    let cross = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    let area = 0.5 * dot(cross, cross).sqrt();
    let sides = dot(u, u) + dot(v, v) + dot(w, w);
    4.0 * 3f64.sqrt() * area / sides
}

/// Whether the cube may use a diagonal between edges `a` and `b`: not when both lie on one
/// of its low faces (that diagonal belongs to the neighbour across the face).
fn diagonal_allowed(a: usize, b: usize) -> bool {
    !matches!(common_face(a, b), Some((_, 0)))
}

/// Triangulates one loop (kept counter-clockwise), maximising the worst triangle quality over
/// the triangulations whose diagonals are all allowed. `None` when there is none.
fn triangulate(ring: &[usize]) -> Option<Vec<[usize; 3]>> {
    let m = ring.len();
    // best[i][j]: (worst quality, summed quality, split k) of the polygon ring[i..=j].
    let mut best = vec![vec![None::<(f64, f64, usize)>; m]; m];
    for len in 2..m {
        for i in 0..m - len {
            let j = i + len;
            // The chord (i, j) is a loop edge only for (0, m - 1).
            let is_loop_edge = i == 0 && j == m - 1;
            if !is_loop_edge && !diagonal_allowed(ring[i], ring[j]) {
                continue;
            }
            for k in i + 1..j {
                let sub = |a: usize, b: usize| {
                    if b == a + 1 {
                        Some((f64::INFINITY, 0.0))
                    } else {
                        best[a][b].map(|(w, s, _)| (w, s))
                    }
                };
                let (Some((w1, s1)), Some((w2, s2))) = (sub(i, k), sub(k, j)) else {
                    continue;
                };
                let q = quality(ring[i], ring[k], ring[j]);
                let cand = (q.min(w1).min(w2), q + s1 + s2, k);
                let better = match best[i][j] {
                    None => true,
                    Some((w, s, _)) => cand.0 > w + 1e-12 || (cand.0 > w - 1e-12 && cand.1 > s),
                };
                if better {
                    best[i][j] = Some(cand);
                }
            }
        }
    }
    let mut triangles = Vec::with_capacity(m - 2);
    let mut stack = vec![(0, m - 1)];
    while let Some((i, j)) = stack.pop() {
        if j <= i + 1 {
            continue;
        }
        let (_, _, k) = best[i][j]?;
        triangles.push([ring[i], ring[k], ring[j]]);
        stack.push((i, k));
        stack.push((k, j));
    }
    Some(triangles)
}

/// The triangles of `case`, or a description of why the construction failed.
fn build_case(case: usize) -> Result<Case, String> {
    let mut out = Case {
        len: 0,
        triangles: [[0; 3]; MAX_TRIANGLES],
    };
    for ring in loops(case) {
        let tris = triangulate(&ring).ok_or_else(|| {
            format!("case {case:#010b}: loop {ring:?} has no allowed triangulation")
        })?;
        for t in tris {
            let slot = out
                .triangles
                .get_mut(usize::from(out.len))
                .ok_or_else(|| format!("case {case:#010b}: more than {MAX_TRIANGLES} triangles"))?;
            *slot = t.map(|e| e as u8);
            out.len += 1;
        }
    }
    Ok(out)
}

/// The 256-entry case table (built once, on first use).
pub(super) fn cases() -> &'static [Case; 256] {
    static TABLE: OnceLock<Box<[Case; 256]>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let empty = Case {
            len: 0,
            triangles: [[0; 3]; MAX_TRIANGLES],
        };
        let mut table = Box::new([empty; 256]);
        for (case, slot) in table.iter_mut().enumerate() {
            match build_case(case) {
                Ok(c) => *slot = c,
                // Cannot happen (the tests build every case); an empty cell keeps the rest usable.
                Err(reason) => tracing::error!("marching cubes table: {reason}"),
            }
        }
        table
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// A cube edge placed in a two-cube frame: (axis, low corner in integer coordinates).
    type GridEdge = (usize, [usize; 3]);

    fn grid_edge(e: usize, origin: [usize; 3]) -> GridEdge {
        let (axis, corner) = edge(e);
        let o = corner_offset(corner);
        (axis, [o[0] + origin[0], o[1] + origin[1], o[2] + origin[2]])
    }

    /// Directed edge uses of one cube's triangles, in grid coordinates.
    fn directed_edges(case: usize, origin: [usize; 3]) -> Vec<(GridEdge, GridEdge)> {
        let mut out = Vec::new();
        for t in cases()[case].triangles() {
            for k in 0..3 {
                let a = grid_edge(usize::from(t[k]), origin);
                let b = grid_edge(usize::from(t[(k + 1) % 3]), origin);
                out.push((a, b));
            }
        }
        out
    }

    fn count(uses: &[(GridEdge, GridEdge)]) -> HashMap<(GridEdge, GridEdge), (u32, u32)> {
        let mut map: HashMap<(GridEdge, GridEdge), (u32, u32)> = HashMap::new();
        for &(a, b) in uses {
            let entry = map.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                entry.0 += 1;
            } else {
                entry.1 += 1;
            }
        }
        map
    }

    #[test]
    fn every_case_builds_and_covers_each_crossed_edge_once() {
        for case in 0..256 {
            let built = build_case(case).unwrap();
            let crossed: Vec<usize> = (0..12)
                .filter(|&e| {
                    let (axis, c) = edge(e);
                    ((case >> c) & 1) != ((case >> (c | 1 << axis)) & 1)
                })
                .collect();
            let mut in_loops: Vec<usize> = loops(case).concat();
            in_loops.sort_unstable();
            assert_eq!(in_loops, crossed, "case {case}");
            let mut used: Vec<usize> = built
                .triangles()
                .iter()
                .flatten()
                .map(|&e| usize::from(e))
                .collect();
            used.sort_unstable();
            used.dedup();
            assert_eq!(
                used, crossed,
                "case {case}: every crossed edge gets a triangle"
            );
            assert_eq!(case == 0 || case == 255, built.len == 0);
            for t in built.triangles() {
                assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2], "case {case}");
            }
        }
    }

    #[test]
    fn interior_edges_are_used_twice_with_opposite_directions() {
        // Edges whose end points share no face can only be used by this one cube.
        for case in 0..256 {
            for (&(a, b), &(fwd, back)) in &count(&directed_edges(case, [0; 3])) {
                let (ea, eb) = (
                    (0..12).find(|&e| grid_edge(e, [0; 3]) == a).unwrap(),
                    (0..12).find(|&e| grid_edge(e, [0; 3]) == b).unwrap(),
                );
                if common_face(ea, eb).is_none() {
                    assert_eq!((fwd, back), (1, 1), "case {case}: edge {a:?}-{b:?}");
                } else {
                    assert!(fwd + back <= 2, "case {case}: edge {a:?}-{b:?}");
                }
            }
        }
    }

    #[test]
    fn face_adjacent_cubes_close_every_shared_edge() {
        // For every axis and every pair of cases that agree on the shared face, each mesh
        // edge with both end points on that face is used exactly once in each direction by the
        // two cubes together. With the test above this covers every mesh edge of any grid.
        for axis in 0..3 {
            let mut upper_origin = [0; 3];
            upper_origin[axis] = 1;
            for lower in 0..256usize {
                // Corner signs of the shared face, seen from the upper cube (bit `axis` = 0).
                let shared: usize = (0..8)
                    .filter(|&c| (c >> axis) & 1 == 1 && (lower >> c) & 1 == 1)
                    .map(|c| 1 << (c & !(1 << axis)))
                    .sum();
                let free: Vec<usize> = (0..8).filter(|&c| (c >> axis) & 1 == 1).collect();
                for bits in 0..16usize {
                    let upper = shared
                        | free
                            .iter()
                            .enumerate()
                            .filter(|&(i, _)| (bits >> i) & 1 == 1)
                            .map(|(_, &c)| 1 << c)
                            .sum::<usize>();
                    let mut uses = directed_edges(lower, [0; 3]);
                    uses.extend(directed_edges(upper, upper_origin));
                    let on_face = |g: &GridEdge| g.0 != axis && g.1[axis] == 1;
                    for (&(a, b), &(fwd, back)) in &count(&uses) {
                        if on_face(&a) && on_face(&b) {
                            assert_eq!(
                                (fwd, back),
                                (1, 1),
                                "axis {axis}, lower {lower:#010b}, upper {upper:#010b}: {a:?}-{b:?}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn single_corner_case_is_oriented_away_from_the_inside_corner() {
        // Corner 0 inside: the triangle's normal must point towards +x+y+z (outside).
        let t = cases()[1].triangles()[0].map(|e| edge_midpoint(usize::from(e)));
        let u = [t[1][0] - t[0][0], t[1][1] - t[0][1], t[1][2] - t[0][2]];
        let v = [t[2][0] - t[0][0], t[2][1] - t[0][1], t[2][2] - t[0][2]];
        let n = [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ];
        assert!(n.iter().all(|&c| c > 0.0), "normal {n:?}");
    }

    #[test]
    fn complementary_cases_have_no_more_triangles_than_needed() {
        let max = cases().iter().map(|c| c.len).max().unwrap();
        assert!(usize::from(max) <= MAX_TRIANGLES);
        // The classic one-corner, two-corner (edge) and four-corner (face) cases.
        assert_eq!(cases()[0b0000_0001].len, 1);
        assert_eq!(cases()[0b0000_0011].len, 2);
        assert_eq!(cases()[0b0000_1111].len, 2);
    }
}
