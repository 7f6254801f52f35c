//! Geometry benchmarks: TSDF of a ~100k-triangle mesh, surface extraction, 3D DWT.
//!
//! `cargo bench -p cns-edit-engine --bench geometry`. Targets on the project's 2-core
//! machine (issue 2): TSDF 64^3 of 100k triangles <= 0.5 s; extraction at 128^3 <= 15 ms.

use cns_edit_engine::geometry::{TriMesh, marching_cubes, primitives, tsdf, tsdf::TsdfParams};
use criterion::{Criterion, criterion_group, criterion_main};
use glam::Vec3;
use std::hint::black_box;
use std::time::Duration;

/// A ~100k-triangle test mesh: a torus soup (half its faces duplicated reversed, like
/// ShapeNet) plus a sphere, so the BVH and the voxeliser see realistic work.
fn mesh_100k() -> TriMesh {
    let mut m = primitives::torus(Vec3::new(0.0, -0.2, 0.0), 0.55, 0.2, 250, 140);
    let s = primitives::sphere(Vec3::new(0.0, 0.45, 0.0), 0.35, 125, 125);
    let base = m.positions.len() as u32;
    m.positions.extend(s.positions);
    m.triangles
        .extend(s.triangles.iter().map(|t| t.map(|i| i + base)));
    m
}

fn bench_tsdf(c: &mut Criterion) {
    let mesh = mesh_100k();
    let mut group = c.benchmark_group(format!("tsdf_{}k_tris", mesh.triangles.len() / 1000));
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    for n in [64, 128] {
        group.bench_function(format!("{n}^3"), |b| {
            b.iter(|| tsdf::tsdf_from_mesh(black_box(&mesh), &TsdfParams::with_resolution(n)))
        });
    }
    group.finish();
}

fn bench_extract(c: &mut Criterion) {
    let mesh = mesh_100k();
    let mut group = c.benchmark_group("marching_cubes");
    group.sample_size(20);
    for n in [64, 128] {
        let volume = tsdf::tsdf_from_mesh(&mesh, &TsdfParams::with_resolution(n))
            .expect("tsdf of the test mesh");
        group.bench_function(format!("{n}^3"), |b| {
            b.iter(|| marching_cubes::extract(black_box(&volume), 0.0))
        });
    }
    group.finish();
}

fn bench_dwt(c: &mut Criterion) {
    use cns_edit_engine::wavelet::{self, Array3, Mode, Wavelet};
    let mesh = mesh_100k();
    let volume = tsdf::tsdf_from_mesh(&mesh, &TsdfParams::with_resolution(64))
        .expect("tsdf of the test mesh");
    let array = Array3::from(&volume);
    let mut group = c.benchmark_group("dwt_idwt_64^3_bior6.8");
    group.sample_size(30);
    for (name, mode, levels) in [
        ("periodization_1_level", Mode::Periodization, 1),
        ("periodization_3_levels", Mode::Periodization, 3),
        ("zero_3_levels", Mode::Zero, 3),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| {
                let coeffs = wavelet::wavedec3(black_box(&array), Wavelet::Bior68, mode, levels)
                    .expect("valid input");
                wavelet::waverec3(&coeffs).expect("valid coefficients")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_tsdf, bench_extract, bench_dwt);
criterion_main!(benches);
