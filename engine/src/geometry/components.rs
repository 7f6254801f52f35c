//! Connected components of a TSDF's solid: the occupied cells (`value < iso`), joined across
//! shared faces (6-connectivity). The edit path uses the count to refuse model corrections
//! that break a shape into pieces, and `cns-edit eval` reports it against the input's.

use super::volume::Volume;

/// The solid's components: how many, and the cell count of each (largest first).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Components {
    /// Cells per component, largest first.
    pub sizes: Vec<usize>,
}

impl Components {
    /// The number of components.
    pub fn count(&self) -> usize {
        self.sizes.len()
    }

    /// The number of components with at least `min_cells` cells.
    pub fn count_at_least(&self, min_cells: usize) -> usize {
        self.sizes.iter().filter(|&&s| s >= min_cells).count()
    }

    /// The share of the solid in its largest component (1 for one piece; small for a shape
    /// in many pieces of like size); `None` without solid.
    pub fn largest_share(&self) -> Option<f64> {
        let total: usize = self.sizes.iter().sum();
        (total > 0).then(|| self.sizes[0] as f64 / total as f64)
    }
}

/// The 6-connected components of the cells of `volume` below `iso`.
pub fn components(volume: &Volume, iso: f32) -> Components {
    let n = volume.n;
    let solid: Vec<bool> = volume.data.iter().map(|&v| v < iso).collect();
    let mut seen = vec![false; solid.len()];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..solid.len() {
        if !solid[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        let mut size = 0usize;
        while let Some(c) = stack.pop() {
            size += 1;
            for_each_face_neighbour(c, n, |next| {
                if solid[next] && !seen[next] {
                    seen[next] = true;
                    stack.push(next);
                }
            });
        }
        sizes.push(size);
    }
    sizes.sort_unstable_by(|a, b| b.cmp(a));
    Components { sizes }
}

/// Calls `f` with the index of each face neighbour of cell `c` of an x-major `n^3` grid.
pub(crate) fn for_each_face_neighbour(c: usize, n: usize, mut f: impl FnMut(usize)) {
    let plane = n * n;
    let (i, j, k) = (c / plane, (c / n) % n, c % n);
    if i > 0 {
        f(c - plane);
    }
    if i + 1 < n {
        f(c + plane);
    }
    if j > 0 {
        f(c - n);
    }
    if j + 1 < n {
        f(c + n);
    }
    if k > 0 {
        f(c - 1);
    }
    if k + 1 < n {
        f(c + 1);
    }
}

/// The number of 6-connected components of the cells of `volume` below `iso`.
pub fn count_components(volume: &Volume, iso: f32) -> usize {
    components(volume, iso).count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_boxes_are_two_components_and_a_bridge_joins_them() {
        let n = 16;
        let in_box = |i: usize, lo: usize, hi: usize| (lo..hi).contains(&i);
        let mut v = Volume::from_fn(n, |i, j, k| {
            let a = in_box(i, 2, 6) && in_box(j, 2, 6) && in_box(k, 2, 6);
            let b = in_box(i, 9, 13) && in_box(j, 2, 6) && in_box(k, 2, 6);
            if a || b { -1.0 } else { 1.0 }
        });
        let c = components(&v, 0.0);
        assert_eq!(c.count(), 2);
        assert_eq!(c.sizes, vec![64, 64]);
        assert_eq!(c.largest_share(), Some(0.5));
        assert_eq!(Components { sizes: vec![] }.largest_share(), None);
        assert_eq!(
            Components {
                sizes: vec![30, 10]
            }
            .largest_share(),
            Some(0.75)
        );
        // A diagonal contact does not join (6-connectivity) ...
        v.set(6, 6, 6, -1.0);
        assert_eq!(count_components(&v, 0.0), 3);
        // ... a face-connected bridge does.
        for i in 6..9 {
            v.set(i, 3, 3, -1.0);
        }
        let c = components(&v, 0.0);
        assert_eq!(
            c.count(),
            2,
            "the bridge joins the boxes; the corner cell stays alone"
        );
        assert_eq!(c.count_at_least(2), 1);
        assert_eq!(count_components(&Volume::filled(n, 1.0), 0.0), 0);
    }
}
