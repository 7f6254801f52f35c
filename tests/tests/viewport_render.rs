//! The viewport's raymarcher rendered offscreen with wgpu (on the CPU adapter, lavapipe, in
//! CI) and compared pixel by pixel with `viewport::cpu_reference`, the same algorithm in
//! Rust: a sphere TSDF and the demo bench at 64^3, 256 x 192 pixels.
//!
//! Bound (per image): mean absolute RGB error < 2/255, at least 99% of pixels with every
//! channel within 8/255, and the hit masks (alpha) agree on at least 99.5% of the pixels.
//! Without an adapter the tests print "skipped: no wgpu adapter" and pass, unless
//! `CNS_REQUIRE_GPU` is set. Images go to a temp dir; with `UPDATE_SNAPSHOTS` the bench also
//! goes to `tests/snapshots/viewport_bench.png`.
//!
//! `cargo test -p cns-edit-tests --test viewport_render -- --ignored --nocapture frame_time`
//! measures ms/frame at 1280 x 800.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use cns_edit_app::viewport::{
    OffscreenTarget, OrbitCamera, SdfRenderer, SdfScene, ViewSettings, ViewUniforms,
    adapter::{self, HeadlessGpu},
    cpu_reference,
};
use cns_edit_engine::geometry::{
    Volume, bvh::MeshBvh, primitives,
    tsdf::{self, TsdfParams},
};
use glam::{Vec2, Vec3};

const WIDTH: u32 = 256;
const HEIGHT: u32 = 192;

fn gpu(test: &str) -> Option<HeadlessGpu> {
    match adapter::headless_gpu(true).expect("wgpu device") {
        Some(gpu) => {
            println!("{test}: adapter {}", adapter::describe(&gpu.adapter.get_info()));
            Some(gpu)
        }
        None => {
            if std::env::var_os("CNS_REQUIRE_GPU").is_some() {
                panic!("{test}: no wgpu adapter and CNS_REQUIRE_GPU is set");
            }
            println!("skipped: no wgpu adapter");
            None
        }
    }
}

fn sphere_scene() -> SdfScene {
    let n = 64;
    let proto = Volume::filled(n, 0.0);
    let centre = Vec3::new(0.05, 0.1, -0.05);
    let volume = Volume::from_fn(n, |i, j, k| {
        primitives::sphere_sdf(proto.cell_center(i, j, k), centre, 0.55).clamp(-0.1, 0.1)
    });
    SdfScene::new(Arc::new(volume), 0.1)
}

fn bench_scene() -> SdfScene {
    let params = TsdfParams::with_resolution(64);
    let volume = tsdf::tsdf_from_mesh(&primitives::demo_bench(), &params).expect("bench tsdf");
    SdfScene::new(Arc::new(volume), params.truncation)
}

fn framed_camera(scene: &SdfScene, width: u32, height: u32) -> OrbitCamera {
    let mut camera = OrbitCamera::default();
    let (lo, hi) = scene.bounds.expect("shape bounds");
    camera.frame(lo, hi, width as f32 / height as f32);
    camera
}

fn render_gpu(gpu: &HeadlessGpu, scene: &SdfScene, uniforms: &ViewUniforms, width: u32, height: u32) -> Vec<u8> {
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT).expect("pipeline");
    let target = OffscreenTarget::new(&gpu.device, width, height);
    target.render(&mut renderer, &gpu.device, &gpu.queue, Some(scene), uniforms);
    target.read_rgba(&gpu.device, &gpu.queue).expect("read back")
}

/// Comparison of a GPU image with the reference.
struct Comparison {
    mean_abs: f64,
    within_8: f64,
    mask_agreement: f64,
    max_abs: u8,
}

fn compare(gpu: &[u8], reference: &cpu_reference::ReferenceImage) -> Comparison {
    let pixels = reference.hit.len();
    assert_eq!(gpu.len(), pixels * 4);
    let (mut sum, mut within, mut agree, mut max_abs) = (0u64, 0usize, 0usize, 0u8);
    for p in 0..pixels {
        let mut worst = 0u8;
        for c in 0..3 {
            let d = gpu[4 * p + c].abs_diff(reference.rgba[4 * p + c]);
            sum += u64::from(d);
            worst = worst.max(d);
        }
        max_abs = max_abs.max(worst);
        within += usize::from(worst <= 8);
        agree += usize::from((gpu[4 * p + 3] > 127) == reference.hit[p]);
    }
    Comparison {
        mean_abs: sum as f64 / (3 * pixels) as f64,
        within_8: within as f64 / pixels as f64,
        mask_agreement: agree as f64 / pixels as f64,
        max_abs,
    }
}

fn check_scene(name: &str, scene: &SdfScene) -> Option<(Vec<u8>, OrbitCamera, ViewUniforms)> {
    let gpu = gpu(name)?;
    let camera = framed_camera(scene, WIDTH, HEIGHT);
    let uniforms = ViewUniforms::new(
        &camera,
        WIDTH as f32,
        HEIGHT as f32,
        Some(scene),
        &ViewSettings::default(),
        true,
    )
    .with_hit_mask_alpha();
    let started = Instant::now();
    let image = render_gpu(&gpu, scene, &uniforms, WIDTH, HEIGHT);
    let gpu_secs = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let reference = cpu_reference::render(Some(scene), &uniforms, WIDTH, HEIGHT);
    let cpu_secs = started.elapsed().as_secs_f64();
    let hits = reference.hit.iter().filter(|&&h| h).count();
    let c = compare(&image, &reference);
    println!(
        "{name}: gpu {gpu_secs:.2} s (incl. pipeline), cpu reference {cpu_secs:.2} s; {hits} hit \
         pixels; mean |err| {:.3}/255, {:.2}% within 8/255, max {}/255, masks agree {:.3}%",
        c.mean_abs,
        100.0 * c.within_8,
        c.max_abs,
        100.0 * c.mask_agreement
    );
    let dir = tempfile::tempdir().expect("tempdir");
    let opaque = with_opaque_alpha(&image);
    let path = dir.path().join(format!("{name}.png"));
    write_png(&path, WIDTH, HEIGHT, &opaque).expect("write png");
    let reference_path = dir.path().join(format!("{name}_reference.png"));
    write_png(&reference_path, WIDTH, HEIGHT, &with_opaque_alpha(&reference.rgba)).expect("write png");
    println!("{name}: wrote {} and {}", path.display(), reference_path.display());

    assert!(hits > (WIDTH * HEIGHT / 20) as usize, "{name}: the shape covers only {hits} pixels");
    assert!(c.mean_abs < 2.0, "{name}: mean abs error {:.3}/255", c.mean_abs);
    assert!(c.within_8 >= 0.99, "{name}: only {:.2}% of pixels within 8/255", 100.0 * c.within_8);
    assert!(
        c.mask_agreement >= 0.995,
        "{name}: hit masks agree on only {:.3}%",
        100.0 * c.mask_agreement
    );
    if std::env::var_os("KEEP_RENDERS").is_some() {
        let keep = dir.keep();
        println!("{name}: kept {}", keep.display());
    }
    Some((image, camera, uniforms))
}

fn with_opaque_alpha(rgba: &[u8]) -> Vec<u8> {
    let mut out = rgba.to_vec();
    for px in out.chunks_exact_mut(4) {
        px[3] = 255;
    }
    out
}

#[test]
fn sphere_matches_cpu_reference() {
    check_scene("viewport_sphere", &sphere_scene());
}

#[test]
fn bench_matches_cpu_reference_and_picking() {
    let scene = bench_scene();
    let Some((image, camera, uniforms)) = check_scene("viewport_bench", &scene) else {
        return;
    };
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("snapshots/viewport_bench.png");
        std::fs::create_dir_all(path.parent().expect("parent")).expect("snapshots dir");
        write_png(&path, WIDTH, HEIGHT, &with_opaque_alpha(&image)).expect("write snapshot");
        println!("updated {}", path.display());
    }

    // Picking: the camera's ray through a pixel the GPU drew as shape hits the bench mesh
    // at the depth the raymarcher found (within two voxels), away from silhouettes.
    let bvh = MeshBvh::new(&primitives::demo_bench());
    let size = Vec2::new(WIDTH as f32, HEIGHT as f32);
    let hit_at = |x: u32, y: u32| image[4 * (y * WIDTH + x) as usize + 3] > 127;
    let (mut checked, mut agreeing) = (0usize, 0usize);
    for y in (2..HEIGHT - 2).step_by(3) {
        for x in (2..WIDTH - 2).step_by(3) {
            let interior = (-2i32..=2).all(|d| {
                hit_at(x.saturating_add_signed(d), y) && hit_at(x, y.saturating_add_signed(d))
            });
            if !interior {
                continue;
            }
            let (origin, dir) = camera.ray(Vec2::new(x as f32 + 0.5, y as f32 + 0.5), size);
            let sdf_t = cpu_reference::trace(&scene, &uniforms, origin, dir);
            let mesh_t = bvh.ray_cast(origin, dir, 100.0).map(|h| h.t);
            checked += 1;
            if let (Some(a), Some(b)) = (sdf_t, mesh_t) {
                agreeing += usize::from((a - b).abs() < 2.0 * scene.volume.voxel_size());
            }
        }
    }
    println!("picking: {agreeing} of {checked} interior pixels agree with the mesh ray cast");
    assert!(checked > 200, "only {checked} interior pixels");
    assert!(agreeing as f64 >= 0.97 * checked as f64, "{agreeing} of {checked}");
}

#[test]
fn uploads_only_on_a_new_generation() {
    let Some(gpu) = gpu("uploads_only_on_a_new_generation") else {
        return;
    };
    let scene = sphere_scene();
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT).expect("pipeline");
    assert_eq!(renderer.uploaded_generation(), None);
    let uniforms = ViewUniforms::new(&OrbitCamera::default(), 8.0, 8.0, Some(&scene), &ViewSettings::default(), true);
    renderer.prepare(&gpu.device, &gpu.queue, Some(&scene), &uniforms);
    assert_eq!(renderer.uploaded_generation(), Some(scene.generation));
    let other = SdfScene::new(scene.volume.clone(), 0.1);
    renderer.prepare(&gpu.device, &gpu.queue, Some(&other), &uniforms);
    assert_eq!(renderer.uploaded_generation(), Some(other.generation));
    // No scene keeps what is uploaded; the shader is told by the uniforms' flag.
    renderer.prepare(&gpu.device, &gpu.queue, None, &uniforms);
    assert_eq!(renderer.uploaded_generation(), Some(other.generation));
}

#[test]
#[ignore = "benchmark: run with --ignored --nocapture"]
fn frame_time() {
    let Some(gpu) = gpu("frame_time") else {
        return;
    };
    let (width, height) = (1280, 800);
    let frames = 30;
    let scene = bench_scene();
    let camera = framed_camera(&scene, width, height);
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT).expect("pipeline");
    let target = OffscreenTarget::new(&gpu.device, width, height);
    let mut uniforms_at = |frame: u32| {
        // Turn the camera a little every frame, as while orbiting.
        let mut c = camera;
        c.yaw += 0.01 * frame as f32;
        let mut settings = ViewSettings::default();
        let variant = std::env::var("VARIANT").unwrap_or_default();
        settings.show_grid = !variant.contains("nogrid");
        let mut u = ViewUniforms::new(&c, width as f32, height as f32, Some(&scene), &settings, true);
        if variant.contains("novol") { u.flags[2] = 0; }
        u
    };
    for frame in 0..2 {
        target.render(&mut renderer, &gpu.device, &gpu.queue, Some(&scene), &uniforms_at(frame));
        cns_edit_app::viewport::renderer::wait_idle(&gpu.device).expect("gpu");
    }
    let cpu_started = process_cpu_secs();
    let started = Instant::now();
    for frame in 0..frames {
        target.render(&mut renderer, &gpu.device, &gpu.queue, Some(&scene), &uniforms_at(frame));
        cns_edit_app::viewport::renderer::wait_idle(&gpu.device).expect("gpu");
    }
    let ms = started.elapsed().as_secs_f64() * 1e3 / f64::from(frames);
    let cpu_ms = cpu_started
        .zip(process_cpu_secs())
        .map(|(a, b)| (b - a) * 1e3 / f64::from(frames));
    println!(
        "frame_time: {width}x{height}, {frames} frames on {}: {ms:.1} ms/frame ({:.1} fps), \
         {} CPU ms/frame over {} cores",
        adapter::describe(&gpu.adapter.get_info()),
        1e3 / ms,
        cpu_ms.map_or("?".to_owned(), |c| format!("{c:.1}")),
        std::thread::available_parallelism().map_or(1, usize::from),
    );
}

/// User + system CPU seconds of this process (all threads, llvmpipe's included), from
/// /proc (Linux only).
fn process_cpu_secs() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let after_name = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    // Fields 14 and 15 of stat(5), counted from the state field (3).
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Writes an RGBA8 image as PNG with stored (uncompressed) deflate blocks: no image crate.
fn write_png(path: &Path, width: u32, height: u32, rgba: &[u8]) -> std::io::Result<()> {
    let row = 4 * width as usize;
    let mut raw = Vec::with_capacity((row + 1) * height as usize);
    for y in 0..height as usize {
        raw.push(0); // filter: none
        raw.extend_from_slice(&rgba[y * row..(y + 1) * row]);
    }
    let mut zlib = vec![0x78, 0x01];
    let mut blocks = raw.chunks(65535).peekable();
    while let Some(block) = blocks.next() {
        zlib.push(u8::from(blocks.peek().is_none()));
        let len = block.len() as u16;
        zlib.extend_from_slice(&len.to_le_bytes());
        zlib.extend_from_slice(&(!len).to_le_bytes());
        zlib.extend_from_slice(block);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &byte in &raw {
        a = (a + u32::from(byte)) % 65521;
        b = (b + a) % 65521;
    }
    zlib.extend_from_slice(&((b << 16) | a).to_be_bytes());

    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 6, 0, 0, 0]); // 8 bit, RGBA, deflate, no filter, no interlace
    for (kind, data) in [(b"IHDR", &ihdr), (b"IDAT", &zlib), (b"IEND", &Vec::new())] {
        png.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let start = png.len();
        png.extend_from_slice(kind);
        png.extend_from_slice(data);
        let crc = crc32(&png[start..]);
        png.extend_from_slice(&crc.to_be_bytes());
    }
    std::fs::write(path, png)
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in bytes {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}
