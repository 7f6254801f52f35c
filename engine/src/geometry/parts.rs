//! Part segmentation of a TSDF's solid, for the editor's Select-part tool: one click selects
//! the leg, slat or seat it lands on.
//!
//! A part is where the shape's cross-section stays alike. Every solid cell has three *chords*,
//! the lengths of the solid runs through it along x, y and z (in the canonical frame, where
//! the parts of furniture line up with the axes; a tilted leg's chords are as steady along
//! it), and its cross-section is the shorter two: a leg's are both short, a seat's one short
//! and one long, so where a leg meets the seat the cross-section jumps several times over and
//! the part ends there. (The longest chord is left out: a line through a ring or a frame jumps
//! from two short runs to one long one where it leaves the hole, which is no boundary.) The
//! parts grow from the deepest cells outward, so a part's reference is the cross-section of
//! its core, not of a rounded rim: a face neighbour joins when its cross-section is within
//! [`NEIGHBOUR_RATIO`] of the cell it grows from and within [`CORE_RATIO`] of the core (so a
//! fillet's slow change cannot carry a leg into the seat), the shorter chord taken
//! [`CHORD_SLACK`] cells longer (voxel rims). The seat's cells above a leg share the leg's long
//! vertical chord and come out as a small piece of their own: a piece whose faces mostly
//! touch one other part is merged into it, as is any piece of fewer than [`MIN_CELLS`] cells.
//!
//! [`Parts::similar`] finds the parts alike in size and extents (the other legs of a bench).

use glam::Vec3;

use super::components::for_each_face_neighbour;
use super::edt;
use super::volume::Volume;

/// Largest ratio between the cross-sections of two neighbouring cells of one part.
pub const NEIGHBOUR_RATIO: f32 = 2.0;

/// Largest ratio between a cell's cross-section and its part's core's (the cell it grew from).
pub const CORE_RATIO: f32 = 4.0;

/// Cells added to the shorter of two chords before they are compared.
pub const CHORD_SLACK: f32 = 2.0;

/// Pieces smaller than this are merged into the neighbour they touch most.
pub const MIN_CELLS: usize = 8;

/// Largest ratio of cell counts, and of each sorted bounding-box extent, between similar parts.
pub const SIMILAR_RATIO: f32 = 1.25;

/// Label of an empty cell.
const EMPTY: u32 = u32::MAX;

/// One part: its cell count and bounding box in cells.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Part {
    /// Number of cells.
    pub cells: usize,
    /// Smallest cell coordinates `(i, j, k)`.
    pub min: [usize; 3],
    /// Largest cell coordinates.
    pub max: [usize; 3],
}

impl Part {
    /// The bounding box's extents in cells, sorted ascending (so a leg matches a leg turned
    /// about an axis).
    pub fn sorted_extents(&self) -> [usize; 3] {
        let mut e = [0, 1, 2].map(|a| self.max[a] - self.min[a] + 1);
        e.sort_unstable();
        e
    }
}

/// The parts of a solid: a label per cell of the `n^3` grid.
#[derive(Clone, Debug)]
pub struct Parts {
    n: usize,
    labels: Vec<u32>,
    parts: Vec<Part>,
}

impl Parts {
    /// Segments the cells of `volume` below `iso` into parts.
    pub fn segment(volume: &Volume, iso: f32) -> Parts {
        let n = volume.n;
        let solid: Vec<bool> = volume.data.iter().map(|&v| v < iso).collect();
        let chords = chords(&solid, n);
        let mut labels = grow(&solid, n, &chords);
        merge_pieces(&mut labels, n);
        let (labels, parts) = compact(labels, n);
        Parts { n, labels, parts }
    }

    /// Cells per axis of the grid.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The number of parts.
    pub fn len(&self) -> usize {
        self.parts.len()
    }

    /// True when the solid is empty.
    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Part `part`'s size and bounds.
    pub fn part(&self, part: usize) -> &Part {
        &self.parts[part]
    }

    /// Part `part`'s bounding box in world units (the full extent of its cells).
    pub fn bounds(&self, part: usize) -> (Vec3, Vec3) {
        let h = 2.0 / self.n as f32;
        let p = &self.parts[part];
        let corner = |c: [usize; 3], add: usize| {
            Vec3::new(
                (c[0] + add) as f32,
                (c[1] + add) as f32,
                (c[2] + add) as f32,
            ) * h
                - Vec3::ONE
        };
        (corner(p.min, 0), corner(p.max, 1))
    }

    /// The part of cell `index` (x-major), `None` for an empty cell.
    pub fn label(&self, index: usize) -> Option<usize> {
        self.labels
            .get(index)
            .copied()
            .filter(|&l| l != EMPTY)
            .map(|l| l as usize)
    }

    /// The part of the solid cell nearest world point `p` (a surface point from a pick lies
    /// on a cell boundary, often in an empty cell): searched within two cells of `p`.
    pub fn part_at(&self, p: Vec3) -> Option<usize> {
        let n = self.n as i64;
        let h = 2.0 / self.n as f32;
        let g = (p + Vec3::ONE) / h - Vec3::splat(0.5);
        let c = g.round();
        let mut best: Option<(f32, usize)> = None;
        for di in -2..=2i64 {
            for dj in -2..=2i64 {
                for dk in -2..=2i64 {
                    let (i, j, k) = (c.x as i64 + di, c.y as i64 + dj, c.z as i64 + dk);
                    if [i, j, k].iter().any(|&x| x < 0 || x >= n) {
                        continue;
                    }
                    let index = ((i * n + j) * n + k) as usize;
                    let Some(part) = self.label(index) else {
                        continue;
                    };
                    let d = Vec3::new(i as f32, j as f32, k as f32).distance_squared(g);
                    if best.is_none_or(|(b, _)| d < b) {
                        best = Some((d, part));
                    }
                }
            }
        }
        best.map(|(_, part)| part)
    }

    /// Whether cell `index` belongs to one of `parts`.
    pub fn in_parts(&self, index: usize, parts: &[usize]) -> bool {
        self.label(index).is_some_and(|l| parts.contains(&l))
    }

    /// The parts alike in size and shape to `part` (itself included): cell counts and each
    /// sorted bounding-box extent within [`SIMILAR_RATIO`] (one cell of slack on the extents).
    pub fn similar(&self, part: usize) -> Vec<usize> {
        let reference = &self.parts[part];
        let close = |a: usize, b: usize, slack: usize| {
            let (lo, hi) = (a.min(b), a.max(b));
            hi as f32 <= SIMILAR_RATIO * (lo + slack) as f32
        };
        let extents = reference.sorted_extents();
        (0..self.parts.len())
            .filter(|&other| {
                let p = &self.parts[other];
                let e = p.sorted_extents();
                close(p.cells, reference.cells, 0) && (0..3).all(|a| close(e[a], extents[a], 1))
            })
            .collect()
    }

    /// The parts of which `cells` (an `n^3` mask on this grid) holds at least half.
    pub fn covered_by(&self, cells: &[bool]) -> Vec<usize> {
        let mut hits = vec![0usize; self.parts.len()];
        for (index, _) in cells.iter().enumerate().filter(|(_, c)| **c) {
            if let Some(part) = self.label(index) {
                hits[part] += 1;
            }
        }
        (0..self.parts.len())
            .filter(|&p| 2 * hits[p] >= self.parts[p].cells)
            .collect()
    }
}

/// The three chords of every cell (`[axis][index]`, 0 for an empty cell): the length of the
/// solid run through the cell along x, y and z.
fn chords(solid: &[bool], n: usize) -> [Vec<u16>; 3] {
    let strides = [n * n, n, 1];
    let mut out = [0; 3].map(|_| vec![0u16; solid.len()]);
    for (axis, chord) in out.iter_mut().enumerate() {
        let stride = strides[axis];
        // The two other axes' strides enumerate the starts of the lines along `axis`.
        let others: Vec<usize> = (0..3).filter(|&a| a != axis).map(|a| strides[a]).collect();
        for u in 0..n {
            for v in 0..n {
                let start = u * others[0] + v * others[1];
                let mut t = 0;
                while t < n {
                    if !solid[start + t * stride] {
                        t += 1;
                        continue;
                    }
                    let begin = t;
                    while t < n && solid[start + t * stride] {
                        t += 1;
                    }
                    let run = (t - begin).min(u16::MAX as usize) as u16;
                    for s in begin..t {
                        chord[start + s * stride] = run;
                    }
                }
            }
        }
    }
    out
}

/// The two shortest chords of cell `c` (its cross-section: a leg's are both short, a seat's
/// one short and one long), ascending. The longest is left out: where a line through a ring
/// or a frame leaves the hole it jumps from two short runs to one long one, which is no
/// boundary between parts.
fn cross_section(chords: &[Vec<u16>; 3], c: usize) -> [u16; 2] {
    let mut s = [chords[0][c], chords[1][c], chords[2][c]];
    s.sort_unstable();
    [s[0], s[1]]
}

/// Whether the cross-sections of cells `a` and `b` agree within `ratio` in both chords, the
/// shorter taken [`CHORD_SLACK`] cells longer (a voxelised curved surface has runs of one or
/// two cells at its rim, next to runs several times longer).
fn alike(chords: &[Vec<u16>; 3], a: usize, b: usize, ratio: f32) -> bool {
    let (x, y) = (cross_section(chords, a), cross_section(chords, b));
    (0..2).all(|i| {
        let (lo, hi) = (x[i].min(y[i]) as f32, x[i].max(y[i]) as f32);
        hi <= ratio * (lo + CHORD_SLACK)
    })
}

/// Grows the parts from the deepest cells outward; returns a label per cell.
fn grow(solid: &[bool], n: usize, chords: &[Vec<u16>; 3]) -> Vec<u32> {
    let depth = edt::squared_distance_to(solid, [n, n, n], false);
    let mut order: Vec<usize> = (0..solid.len()).filter(|&c| solid[c]).collect();
    order.sort_by(|&a, &b| depth[b].total_cmp(&depth[a]).then(a.cmp(&b)));
    let mut labels = vec![EMPTY; solid.len()];
    let mut next = 0u32;
    let mut stack = Vec::new();
    for &core in &order {
        if labels[core] != EMPTY {
            continue;
        }
        labels[core] = next;
        stack.push(core);
        while let Some(c) = stack.pop() {
            for_each_face_neighbour(c, n, |m| {
                if solid[m]
                    && labels[m] == EMPTY
                    && alike(chords, c, m, NEIGHBOUR_RATIO)
                    && alike(chords, core, m, CORE_RATIO)
                {
                    labels[m] = next;
                    stack.push(m);
                }
            });
        }
        next += 1;
    }
    labels
}

/// Merges every piece whose faces mostly touch one other part (or that has fewer than
/// [`MIN_CELLS`] cells) into the part it touches most, smallest pieces first, until none is
/// left.
fn merge_pieces(labels: &mut [u32], n: usize) {
    loop {
        let count = labels
            .iter()
            .filter(|&&l| l != EMPTY)
            .max()
            .map_or(0, |&m| m as usize + 1);
        let mut cells = vec![0usize; count];
        let mut boundary = vec![0usize; count];
        let mut contact: std::collections::HashMap<(u32, u32), usize> = Default::default();
        for (c, &l) in labels.iter().enumerate() {
            if l == EMPTY {
                continue;
            }
            cells[l as usize] += 1;
            let mut faces = 6;
            for_each_face_neighbour(c, n, |m| {
                faces -= 1;
                let other = labels[m];
                if other != l {
                    boundary[l as usize] += 1;
                    if other != EMPTY {
                        *contact.entry((l, other)).or_default() += 1;
                    }
                }
            });
            // Faces on the grid's border are boundary too.
            boundary[l as usize] += faces;
        }
        let mut best = vec![(0usize, EMPTY); count];
        for (&(from, to), &shared) in &contact {
            let b = &mut best[from as usize];
            if shared > b.0 || (shared == b.0 && to < b.1) {
                *b = (shared, to);
            }
        }
        let mut by_size: Vec<usize> = (0..count).filter(|&p| cells[p] > 0).collect();
        by_size.sort_by_key(|&p| (cells[p], p));
        let mut into: Vec<u32> = (0..count as u32).collect();
        let mut touched = vec![false; count];
        let mut merged = false;
        for p in by_size {
            let (shared, q) = best[p];
            if q == EMPTY || touched[p] || touched[q as usize] {
                continue;
            }
            if 2 * shared >= boundary[p] || cells[p] < MIN_CELLS {
                into[p] = q;
                touched[p] = true;
                touched[q as usize] = true;
                merged = true;
            }
        }
        if !merged {
            return;
        }
        for l in labels.iter_mut().filter(|l| **l != EMPTY) {
            *l = into[*l as usize];
        }
    }
}

/// Renumbers the labels 0.. in order of first appearance and measures each part.
fn compact(mut labels: Vec<u32>, n: usize) -> (Vec<u32>, Vec<Part>) {
    let mut map = std::collections::HashMap::new();
    let mut parts: Vec<Part> = Vec::new();
    for (c, l) in labels.iter_mut().enumerate() {
        if *l == EMPTY {
            continue;
        }
        let next = map.len() as u32;
        let id = *map.entry(*l).or_insert(next);
        *l = id;
        let at = [c / (n * n), (c / n) % n, c % n];
        if id as usize == parts.len() {
            parts.push(Part {
                cells: 0,
                min: at,
                max: at,
            });
        }
        let part = &mut parts[id as usize];
        part.cells += 1;
        for (a, &x) in at.iter().enumerate() {
            part.min[a] = part.min[a].min(x);
            part.max[a] = part.max[a].max(x);
        }
    }
    (labels, parts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::primitives;

    /// The demo bench's boxes (seat, backrest, two posts, four legs) as an exact SDF volume.
    fn bench(n: usize, boxes: &[(Vec3, Vec3)]) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            boxes
                .iter()
                .map(|&(lo, hi)| primitives::cuboid_sdf(p, lo, hi))
                .fold(f32::INFINITY, f32::min)
        })
    }

    fn demo_boxes() -> Vec<(Vec3, Vec3)> {
        primitives::DEMO_BENCH_BOXES.to_vec()
    }

    /// Cells of `v` inside box `b` (solid ones).
    fn cells_in(v: &Volume, b: (Vec3, Vec3)) -> Vec<usize> {
        (0..v.data.len())
            .filter(|&c| {
                let p = v.center_of_index(c);
                v.data[c] < 0.0 && p.cmpge(b.0).all() && p.cmple(b.1).all()
            })
            .collect()
    }

    #[test]
    fn each_leg_of_the_bench_is_one_part() {
        for n in [64, 128] {
            let boxes = demo_boxes();
            let v = bench(n, &boxes);
            let parts = Parts::segment(&v, 0.0);
            for (b, leg) in boxes[4..].iter().enumerate() {
                let centre = 0.5 * (leg.0 + leg.1);
                let part = parts.part_at(centre).expect("a leg's centre is solid");
                let selected: Vec<usize> = (0..v.data.len())
                    .filter(|&c| parts.in_parts(c, &[part]))
                    .collect();
                let own = cells_in(&v, *leg);
                let hit = own.iter().filter(|&&c| parts.in_parts(c, &[part])).count();
                let outside = selected.len() - hit;
                let others: usize =
                    (0..v.data.len()).filter(|&c| v.data[c] < 0.0).count() - own.len();
                assert!(
                    hit as f32 >= 0.9 * own.len() as f32,
                    "n {n} leg {b}: {hit} of its {} cells",
                    own.len()
                );
                assert!(
                    (outside as f32) < 0.05 * others as f32,
                    "n {n} leg {b}: {outside} cells of other parts"
                );
                // Its bounds are the leg's box, to within a cell.
                let (lo, hi) = parts.bounds(part);
                let cell = 2.0 / n as f32;
                assert!(
                    (lo - leg.0).abs().max_element() <= cell
                        && (hi - leg.1).abs().max_element() <= cell,
                    "n {n} leg {b}: bounds {lo} - {hi}"
                );
                // A click on the leg's surface finds the same part.
                let side = Vec3::new(leg.0.x, centre.y, centre.z);
                assert_eq!(parts.part_at(side), Some(part), "n {n} leg {b}");
                // The similar parts are the four legs.
                let similar = parts.similar(part);
                let legs: Vec<usize> = boxes[4..]
                    .iter()
                    .map(|l| parts.part_at(0.5 * (l.0 + l.1)).expect("solid"))
                    .collect();
                let mut expected = legs.clone();
                expected.sort_unstable();
                expected.dedup();
                assert_eq!(expected.len(), 4, "n {n}: the legs are four parts");
                assert_eq!(similar, expected, "n {n}: similar to leg {b}");
            }
            // The seat is one part too, and not similar to anything else.
            let seat = parts.part_at(Vec3::new(0.0, -0.01, 0.0)).expect("solid");
            assert_eq!(parts.similar(seat), vec![seat], "n {n}");
            let seat_cells = cells_in(&v, boxes[0]);
            let in_seat = seat_cells
                .iter()
                .filter(|&&c| parts.in_parts(c, &[seat]))
                .count();
            assert!(
                in_seat as f32 >= 0.9 * seat_cells.len() as f32,
                "n {n}: {in_seat} of the seat's {} cells",
                seat_cells.len()
            );
        }
    }

    #[test]
    fn a_tilted_round_leg_under_a_slab_is_one_part() {
        // A slab with a cylinder leg leaning 20 degrees, at 96^3.
        let n = 96;
        let proto = Volume::filled(n, 0.0);
        let tilt = glam::Quat::from_rotation_z(20f32.to_radians());
        let (top, bottom) = (Vec3::new(0.0, -0.05, 0.0), Vec3::new(0.0, -0.75, 0.0));
        let (a, b) = (tilt * top, tilt * bottom);
        let leg_sdf = |p: Vec3| {
            let ab = b - a;
            let t = ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
            let radial = (p - (a + ab * t)).length() - 0.08;
            let along = ((p - a).dot(ab.normalize()) - ab.length() * 0.5).abs() - ab.length() * 0.5;
            radial.max(along)
        };
        let slab = (Vec3::new(-0.7, -0.05, -0.5), Vec3::new(0.7, 0.05, 0.5));
        let v = Volume::from_fn(n, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            leg_sdf(p).min(primitives::cuboid_sdf(p, slab.0, slab.1))
        });
        let parts = Parts::segment(&v, 0.0);
        let part = parts
            .part_at(0.5 * (a + b))
            .expect("the leg's middle is solid");
        let (mut own, mut hit, mut others, mut leaked) = (0, 0, 0, 0);
        for c in (0..v.data.len()).filter(|&c| v.data[c] < 0.0) {
            let p = v.center_of_index(c);
            let selected = parts.in_parts(c, &[part]);
            if p.y < slab.0.y {
                own += 1;
                hit += usize::from(selected);
            } else {
                others += 1;
                leaked += usize::from(selected);
            }
        }
        assert!(hit * 10 >= own * 9, "{hit} of the leg's {own} cells");
        assert!(
            leaked * 20 < others,
            "{leaked} of the slab's {others} cells"
        );
    }

    #[test]
    fn a_smooth_shape_is_one_part_and_empty_space_none() {
        let n = 48;
        let proto = Volume::filled(n, 0.0);
        let v = Volume::from_fn(n, |i, j, k| {
            primitives::torus_sdf(proto.cell_center(i, j, k), Vec3::ZERO, 0.5, 0.2)
        });
        let parts = Parts::segment(&v, 0.0);
        assert_eq!(parts.len(), 1);
        assert_eq!(parts.part_at(Vec3::new(0.0, 0.0, 0.0)), None);
        assert_eq!(parts.part_at(Vec3::new(0.5, 0.0, 0.0)), Some(0));
        let empty = Parts::segment(&Volume::filled(8, 1.0), 0.0);
        assert!(empty.is_empty());
        assert_eq!(empty.part_at(Vec3::ZERO), None);
    }

    #[test]
    fn covered_by_names_the_parts_a_mask_mostly_holds() {
        let boxes = demo_boxes();
        let v = bench(64, &boxes);
        let parts = Parts::segment(&v, 0.0);
        let leg = parts
            .part_at(0.5 * (boxes[4].0 + boxes[4].1))
            .expect("solid");
        let mut mask = vec![false; v.data.len()];
        for c in cells_in(&v, boxes[4]) {
            mask[c] = true;
        }
        assert_eq!(parts.covered_by(&mask), vec![leg]);
        assert!(parts.covered_by(&vec![false; v.data.len()]).is_empty());
    }
}
