//! The viewport's mesh mode (the engine's streamed preview meshes, `shaders/mesh.wgsl`)
//! rendered offscreen on the CPU adapter and held against the raymarch of the same shape:
//! a sphere TSDF at 64^3 and its marching-cubes mesh, 256 x 192 pixels.
//!
//! Bound: the hit masks (alpha) of the two modes agree on at least 99.5% of the pixels and the
//! mean absolute RGB difference is below 2/255 (same lighting; the mesh has interpolated
//! vertex normals and no ambient occlusion; on lavapipe: masks 100%, mean 0.08/255). With a painted
//! region, the mesh's pixels inside it are tinted (redder) too. Without an adapter: skipped
//! (listed by `scripts/test.sh`), or a failure when `CNS_REQUIRE_GPU` is set.

use std::sync::Arc;

use cns_edit_app::viewport::{
    OffscreenTarget, OrbitCamera, PreviewMesh, RegionOverlay, SdfRenderer, SdfScene, ViewSettings,
    ViewUniforms,
    adapter::{self, HeadlessGpu},
};
use cns_edit_engine::geometry::{Volume, pipeline, primitives};
use glam::Vec3;

const WIDTH: u32 = 256;
const HEIGHT: u32 = 192;

fn gpu(test: &str) -> Option<HeadlessGpu> {
    match adapter::headless_gpu(true).expect("wgpu device") {
        Some(gpu) => Some(gpu),
        None => {
            cns_edit_tests::skip(test, cns_edit_tests::Needs::Gpu, "no wgpu adapter");
            None
        }
    }
}

fn sphere_volume() -> Volume {
    let n = 64;
    let proto = Volume::filled(n, 0.0);
    Volume::from_fn(n, |i, j, k| {
        primitives::sphere_sdf(proto.cell_center(i, j, k), Vec3::new(0.05, 0.1, 0.0), 0.55)
            .clamp(-0.1, 0.1)
    })
}

fn render(
    gpu: &HeadlessGpu,
    scene: &SdfScene,
    uniforms: &ViewUniforms,
    preview: Option<&PreviewMesh>,
    region: Option<&RegionOverlay>,
) -> Vec<u8> {
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT).expect("pipelines");
    renderer.set_region(&gpu.device, &gpu.queue, region);
    renderer.set_preview(&gpu.device, &gpu.queue, preview);
    assert_eq!(renderer.shows_preview(), preview.is_some());
    let target = OffscreenTarget::new(&gpu.device, WIDTH, HEIGHT);
    let size = preview.map(|_| [WIDTH, HEIGHT]);
    target.render(
        &mut renderer,
        &gpu.device,
        &gpu.queue,
        Some(scene),
        uniforms,
        size,
    );
    target
        .read_rgba(&gpu.device, &gpu.queue)
        .expect("read back")
}

#[test]
fn mesh_mode_matches_the_raymarch_of_the_same_shape() {
    let Some(gpu) = gpu("mesh_mode_matches_the_raymarch") else {
        return;
    };
    let volume = Arc::new(sphere_volume());
    let mesh = pipeline::surface(&volume);
    let scene = SdfScene::new(volume, 0.1);
    let mut camera = OrbitCamera::default();
    let (lo, hi) = scene.bounds.expect("bounds");
    camera.frame(lo, hi, WIDTH as f32 / HEIGHT as f32);
    let settings = ViewSettings::default();
    let uniforms = ViewUniforms::new(
        &camera,
        WIDTH as f32,
        HEIGHT as f32,
        Some(&scene),
        &settings,
        true,
    )
    .with_hit_mask_alpha();
    let raymarch = render(&gpu, &scene, &uniforms, None, None);
    let preview = PreviewMesh::new(&mesh);
    let meshed = render(&gpu, &scene, &uniforms, Some(&preview), None);
    let pixels = (WIDTH * HEIGHT) as usize;
    let (mut agree, mut sum, mut hits) = (0usize, 0u64, 0usize);
    for p in 0..pixels {
        let (a, b) = (raymarch[4 * p + 3] > 127, meshed[4 * p + 3] > 127);
        agree += usize::from(a == b);
        hits += usize::from(b);
        for c in 0..3 {
            sum += u64::from(raymarch[4 * p + c].abs_diff(meshed[4 * p + c]));
        }
    }
    let agreement = agree as f64 / pixels as f64;
    let mean = sum as f64 / (3 * pixels) as f64;
    println!("mesh mode vs raymarch: masks agree {agreement:.4}, mean |rgb| {mean:.2}/255");
    assert!(hits > pixels / 10, "the mesh covers {hits} pixels");
    assert!(agreement >= 0.995, "{agreement}");
    assert!(mean < 2.0, "{mean}");

    // A painted region over the whole upper half tints the mesh there.
    let n = 32;
    let texels: Vec<u8> = (0..n * n * n)
        .map(|c| if (c / n) % n >= n / 2 { 255 } else { 0 })
        .collect();
    let region = RegionOverlay::new(n, texels);
    let tinted = render(
        &gpu,
        &scene,
        &uniforms.with_region_mask(n),
        Some(&preview),
        Some(&region),
    );
    let redder = (0..pixels)
        .filter(|&p| meshed[4 * p + 3] > 127)
        .filter(|&p| {
            let red = |img: &[u8]| i32::from(img[4 * p]) - i32::from(img[4 * p + 2]);
            red(&tinted) > red(&meshed) + 20
        })
        .count();
    assert!(redder > hits / 5, "{redder} of {hits} mesh pixels tinted");
}
