//! Analytic shapes as meshes and signed distance functions: the reference cases of the TSDF
//! tests and handy demo geometry.

use glam::Vec3;
use std::f32::consts::TAU;

use super::mesh::TriMesh;

/// A UV sphere of `radius` about `center` with `rings` x `segments` quads, outward CCW.
pub fn sphere(center: Vec3, radius: f32, rings: usize, segments: usize) -> TriMesh {
    let rings = rings.max(2);
    let segments = segments.max(3);
    let mut positions = vec![center + Vec3::Y * radius];
    for r in 1..rings {
        let phi = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..segments {
            let theta = TAU * s as f32 / segments as f32;
            let dir = Vec3::new(phi.sin() * theta.cos(), phi.cos(), phi.sin() * theta.sin());
            positions.push(center + dir * radius);
        }
    }
    positions.push(center - Vec3::Y * radius);
    let south = (positions.len() - 1) as u32;
    let ring = |r: usize, s: usize| (1 + (r - 1) * segments + s % segments) as u32;
    let mut triangles = Vec::new();
    for s in 0..segments {
        triangles.push([0, ring(1, s + 1), ring(1, s)]);
        triangles.push([south, ring(rings - 1, s), ring(rings - 1, s + 1)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            let (a, b) = (ring(r, s), ring(r, s + 1));
            let (c, d) = (ring(r + 1, s), ring(r + 1, s + 1));
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    TriMesh::new(positions, triangles)
}

/// An axis-aligned box `[min, max]`, 12 triangles, outward CCW.
pub fn cuboid(min: Vec3, max: Vec3) -> TriMesh {
    let p = |x: bool, y: bool, z: bool| {
        Vec3::new(
            if x { max.x } else { min.x },
            if y { max.y } else { min.y },
            if z { max.z } else { min.z },
        )
    };
    let positions = (0..8)
        .map(|i| p(i & 1 != 0, i & 2 != 0, i & 4 != 0))
        .collect();
    // Corner i has x = bit 0, y = bit 1, z = bit 2.
    let quads = [
        [0, 4, 6, 2], // -x
        [1, 3, 7, 5], // +x
        [0, 1, 5, 4], // -y
        [2, 6, 7, 3], // +y
        [0, 2, 3, 1], // -z
        [4, 5, 7, 6], // +z
    ];
    let triangles = quads
        .iter()
        .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
        .collect();
    TriMesh::new(positions, triangles)
}

/// A closed cylinder about the Y axis through `center`: `radius`, `height`, `segments` sides,
/// outward CCW.
pub fn cylinder(center: Vec3, radius: f32, height: f32, segments: usize) -> TriMesh {
    let segments = segments.max(3);
    let half = 0.5 * height;
    let mut positions = Vec::with_capacity(2 * segments + 2);
    for s in 0..segments {
        let a = TAU * s as f32 / segments as f32;
        let (x, z) = (radius * a.cos(), radius * a.sin());
        positions.push(center + Vec3::new(x, -half, z));
        positions.push(center + Vec3::new(x, half, z));
    }
    positions.push(center - Vec3::Y * half);
    positions.push(center + Vec3::Y * half);
    let (bottom, top) = ((2 * segments) as u32, (2 * segments + 1) as u32);
    let mut triangles = Vec::with_capacity(4 * segments);
    for s in 0..segments {
        let (a, b) = ((2 * s) as u32, (2 * ((s + 1) % segments)) as u32);
        triangles.push([a, a + 1, b + 1]);
        triangles.push([a, b + 1, b]);
        triangles.push([bottom, a, b]);
        triangles.push([top, b + 1, a + 1]);
    }
    TriMesh::new(positions, triangles)
}

/// Several closed meshes as one (overlapping parts stay separate shells: the TSDF takes
/// their union).
pub fn soup(parts: impl IntoIterator<Item = TriMesh>) -> TriMesh {
    let mut mesh = TriMesh::default();
    for part in parts {
        let base = mesh.positions.len() as u32;
        mesh.positions.extend(part.positions);
        mesh.triangles
            .extend(part.triangles.iter().map(|t| t.map(|i| i + base)));
    }
    mesh
}

/// A torus about the Y axis: ring radius `major`, tube radius `minor`, outward CCW.
pub fn torus(center: Vec3, major: f32, minor: f32, rings: usize, sides: usize) -> TriMesh {
    let mut positions = Vec::with_capacity(rings * sides);
    for r in 0..rings {
        let u = TAU * r as f32 / rings as f32;
        for s in 0..sides {
            let v = TAU * s as f32 / sides as f32;
            let w = major + minor * v.cos();
            positions.push(center + Vec3::new(w * u.cos(), minor * v.sin(), w * u.sin()));
        }
    }
    let id = |r: usize, s: usize| ((r % rings) * sides + s % sides) as u32;
    let mut triangles = Vec::with_capacity(2 * rings * sides);
    for r in 0..rings {
        for s in 0..sides {
            let (a, b, c, d) = (id(r, s), id(r + 1, s), id(r + 1, s + 1), id(r, s + 1));
            triangles.push([a, c, b]);
            triangles.push([a, d, c]);
        }
    }
    TriMesh::new(positions, triangles)
}

/// An airplane (fuselage along z, wings, tailplane and fin): a shape a bench or chair model
/// was never meant for (the honest-limits test and the fit measures' checks).
pub fn airplane() -> TriMesh {
    let mut fuselage = cylinder(Vec3::ZERO, 0.12, 1.8, 32);
    fuselage.transform_points(|p| Vec3::new(p.x, p.z, p.y));
    soup([
        fuselage,
        cuboid(Vec3::new(-0.9, -0.02, -0.1), Vec3::new(0.9, 0.02, 0.25)),
        cuboid(Vec3::new(-0.35, -0.02, -0.85), Vec3::new(0.35, 0.02, -0.7)),
        cuboid(Vec3::new(-0.02, 0.0, -0.88), Vec3::new(0.02, 0.35, -0.7)),
    ])
}

/// A machined part: a wheel of 12 teeth on a hub (see [`airplane`]).
pub fn gear() -> TriMesh {
    let mut parts = vec![
        cylinder(Vec3::ZERO, 0.6, 0.2, 48),
        cylinder(Vec3::ZERO, 0.22, 0.5, 32),
    ];
    for t in 0..12 {
        let mut tooth = cuboid(Vec3::new(0.55, -0.1, -0.06), Vec3::new(0.75, 0.1, 0.06));
        let turn = glam::Quat::from_rotation_y(TAU * t as f32 / 12.0);
        tooth.transform_points(|p| turn * p);
        parts.push(tooth);
    }
    soup(parts)
}

/// A simple procedural bench (seat, backrest, four legs) as a soup of overlapping boxes, in
/// canonical coordinates: the stand-in default shape until a learned model ships.
pub fn demo_bench() -> TriMesh {
    box_soup(&DEMO_BENCH_BOXES)
}

/// The boxes `(min, max)` of [`demo_bench`]: the seat, the backrest and its two posts, then
/// the four legs (the tests that know its parts analytically read them here).
pub const DEMO_BENCH_BOXES: [(Vec3, Vec3); 8] = [
    // Seat.
    (Vec3::new(-0.85, -0.05, -0.3), Vec3::new(0.85, 0.03, 0.3)),
    // Backrest and its two posts.
    (Vec3::new(-0.85, 0.25, 0.24), Vec3::new(0.85, 0.45, 0.3)),
    (Vec3::new(-0.8, 0.03, 0.24), Vec3::new(-0.7, 0.25, 0.3)),
    (Vec3::new(0.7, 0.03, 0.24), Vec3::new(0.8, 0.25, 0.3)),
    // Legs.
    (Vec3::new(-0.8, -0.45, -0.28), Vec3::new(-0.7, -0.05, -0.18)),
    (Vec3::new(0.7, -0.45, -0.28), Vec3::new(0.8, -0.05, -0.18)),
    (Vec3::new(-0.8, -0.45, 0.18), Vec3::new(-0.7, -0.05, 0.28)),
    (Vec3::new(0.7, -0.45, 0.18), Vec3::new(0.8, -0.05, 0.28)),
];

/// A simple procedural chair (seat, backrest, four legs) as a soup of overlapping boxes, posed
/// like the ModelNet10 chairs of the training data (see `data::npy`): y up with the legs at the
/// bottom and the backrest at +z, the height spanning [-0.9, 0.9] as the canonical frame of an
/// imported mesh fits it.
pub fn demo_chair() -> TriMesh {
    let boxes = [
        // Seat.
        (Vec3::new(-0.42, -0.12, -0.4), Vec3::new(0.42, 0.0, 0.4)),
        // Backrest and its two posts.
        (Vec3::new(-0.42, 0.3, 0.3), Vec3::new(0.42, 0.9, 0.4)),
        (Vec3::new(-0.42, 0.0, 0.3), Vec3::new(-0.32, 0.3, 0.4)),
        (Vec3::new(0.32, 0.0, 0.3), Vec3::new(0.42, 0.3, 0.4)),
        // Legs.
        (Vec3::new(-0.42, -0.9, -0.4), Vec3::new(-0.32, -0.12, -0.3)),
        (Vec3::new(0.32, -0.9, -0.4), Vec3::new(0.42, -0.12, -0.3)),
        (Vec3::new(-0.42, -0.9, 0.3), Vec3::new(-0.32, -0.12, 0.4)),
        (Vec3::new(0.32, -0.9, 0.3), Vec3::new(0.42, -0.12, 0.4)),
    ];
    box_soup(&boxes)
}

/// The procedural demo shape of a model category (`"chair"`: [`demo_chair`]; anything else:
/// [`demo_bench`]).
pub fn demo_shape(category: &str) -> TriMesh {
    match category {
        "chair" => demo_chair(),
        _ => demo_bench(),
    }
}

/// Boxes `(min, max)` as one mesh of overlapping closed cuboids.
fn box_soup(boxes: &[(Vec3, Vec3)]) -> TriMesh {
    soup(boxes.iter().map(|&(lo, hi)| cuboid(lo, hi)))
}

/// Exact signed distance to a sphere.
pub fn sphere_sdf(p: Vec3, center: Vec3, radius: f32) -> f32 {
    (p - center).length() - radius
}

/// Exact signed distance to an axis-aligned box.
pub fn cuboid_sdf(p: Vec3, min: Vec3, max: Vec3) -> f32 {
    let c = 0.5 * (min + max);
    let half = 0.5 * (max - min);
    let q = (p - c).abs() - half;
    q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
}

/// Exact signed distance to a torus about the Y axis.
pub fn torus_sdf(p: Vec3, center: Vec3, major: f32, minor: f32) -> f32 {
    let q = p - center;
    let ring = (q.x * q.x + q.z * q.z).sqrt() - major;
    (ring * ring + q.y * q.y).sqrt() - minor
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_are_closed_and_outward() {
        for m in [
            sphere(Vec3::ZERO, 0.5, 16, 32),
            cuboid(Vec3::splat(-0.3), Vec3::new(0.4, 0.2, 0.5)),
            torus(Vec3::ZERO, 0.5, 0.2, 32, 16),
            cylinder(Vec3::new(0.1, 0.0, -0.2), 0.3, 0.8, 24),
        ] {
            let s = m.stats();
            assert!(s.watertight, "{s:?}");
            // Outward orientation: positive signed volume.
            let vol: f32 = (0..m.triangles.len())
                .map(|t| {
                    let [a, b, c] = m.triangle(t);
                    a.dot(b.cross(c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0);
        }
    }

    #[test]
    fn demo_chair_stands_on_its_legs_with_the_backrest_behind() {
        let chair = demo_shape("chair");
        let (lo, hi) = chair.positions.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(a, b), &p| (a.min(p), b.max(p)),
        );
        // The height spans the canonical frame's [-0.9, 0.9]; narrower than tall.
        assert!(
            (lo.y + 0.9).abs() < 1e-6 && (hi.y - 0.9).abs() < 1e-6,
            "{lo} {hi}"
        );
        assert!(hi.x - lo.x < hi.y - lo.y);
        // Everything above the seat is at the back (+z), as in the chair data.
        let above: Vec<&Vec3> = chair.positions.iter().filter(|p| p.y > 0.05).collect();
        assert!(!above.is_empty() && above.iter().all(|p| p.z >= 0.3));
        assert_eq!(demo_shape("bench").positions, demo_bench().positions);
    }
}
