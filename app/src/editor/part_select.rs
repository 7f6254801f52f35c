//! The Select-part tool: the part under the pointer is outlined by its box, a click on the
//! surface makes it the region (Shift adds it, Erase removes it), and Select similar parts adds every part alike the ones the
//! region holds (the other legs). The parts are the engine's chord segmentation
//! ([`Parts::segment`]) of the document's present state, computed on the first click and kept
//! until the state changes.

use super::*;
use cns_edit_engine::geometry::parts::Parts;
use cns_edit_engine::measure::SURFACE_TOLERANCE;

impl EditorApp {
    /// The parts of the document's present state (segmented once per state).
    fn parts(&mut self) -> Arc<Parts> {
        let state = self.doc.current();
        if let Some((id, parts)) = &self.parts
            && *id == state.id
        {
            return parts.clone();
        }
        let started = std::time::Instant::now();
        let parts = Arc::new(Parts::segment(&state.volume, -SURFACE_TOLERANCE));
        tracing::info!(
            parts = parts.len(),
            ms = started.elapsed().as_secs_f64() * 1e3,
            "segmented the shape into parts"
        );
        self.parts = Some((state.id, parts.clone()));
        parts
    }

    /// For each cell of the region mask, the cell of `parts`' grid holding its centre.
    fn mask_to_parts_index(&self, parts: &Parts) -> impl Fn(usize) -> usize + use<> {
        let (m, n) = (self.tools.mask.n(), parts.n());
        move |index| {
            if m == n {
                return index;
            }
            let (i, j, k) = (index / (m * m), (index / m) % m, index % m);
            let at = |c: usize| ((c as f32 + 0.5) * n as f32 / m as f32) as usize;
            let (i, j, k) = (at(i).min(n - 1), at(j).min(n - 1), at(k).min(n - 1));
            (i * n + j) * n + k
        }
    }

    /// Selects the part under surface point `p`: it becomes the region, or with `add` joins
    /// it (the Erase toggle removes it instead). Returns whether a part was found there.
    pub(super) fn select_part_at(&mut self, p: Vec3, add: bool) -> bool {
        let parts = self.parts();
        let Some(part) = parts.part_at(p) else {
            return false;
        };
        let to_parts = self.mask_to_parts_index(&parts);
        let erase = self.tools.erase;
        self.tools.mask.select(
            |index| parts.in_parts(to_parts(index), &[part]),
            !add,
            erase,
        );
        true
    }

    /// With the Select-part tool, the bounding box of the part under the pointer (what a
    /// click would select), for the viewport's hover marker.
    pub(super) fn hovered_part_box(&mut self) -> Option<(Vec3, Vec3)> {
        if self.tools.tool != Tool::Part {
            return None;
        }
        let hit = self.hover?;
        let parts = self.parts();
        parts.part_at(hit.point).map(|part| parts.bounds(part))
    }

    /// Adds to the region every part alike one the region mostly holds ([`Parts::similar`]);
    /// returns how many parts were added.
    pub fn select_similar_parts(&mut self) -> usize {
        let parts = self.parts();
        let to_parts = self.mask_to_parts_index(&parts);
        let mut held = vec![false; parts.n().pow(3)];
        for (index, _) in self.tools.mask.cells().iter().enumerate().filter(|c| *c.1) {
            held[to_parts(index)] = true;
        }
        let covered = parts.covered_by(&held);
        let mut similar: Vec<usize> = covered.iter().flat_map(|&p| parts.similar(p)).collect();
        similar.sort_unstable();
        similar.dedup();
        let added = similar.iter().filter(|p| !covered.contains(p)).count();
        self.tools.mask.select(
            |index| parts.in_parts(to_parts(index), &similar),
            false,
            false,
        );
        added
    }
}
