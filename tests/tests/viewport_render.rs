//! The viewport's raymarcher rendered offscreen with wgpu (on the CPU adapter, lavapipe, in
//! CI) and compared pixel by pixel with `viewport::cpu_reference`, the same algorithm in
//! Rust: a sphere TSDF and the demo bench at 64^3, 256 x 192 pixels.
//!
//! Bound (per image, hardware-filtered sampling as the app uses it): mean absolute RGB error
//! < 2/255, at least 99% of pixels with every channel within 8/255, and the hit masks (alpha)
//! agree on at least 99.5% of the pixels. The exact sampling mode (the reference's trilinear
//! arithmetic in the shader) must also reach mean < 0.25/255 and 99.9% mask agreement. On
//! lavapipe both measure about 0.005/255 mean, 100% within 8/255, masks 99.998-100%. The
//! reduced-resolution path (half size, stretched by the blit) is held against the reference
//! at half size upsampled bilinearly: mean < 1/255. Without an adapter the tests are skipped
//! (listed by `scripts/test.sh`), or fail when `CNS_REQUIRE_GPU` is set. Images go to a temp
//! dir; with `UPDATE_SNAPSHOTS` the bench also goes to `tests/snapshots/viewport_bench.png`.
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
    offscreen::wait_idle,
    renderer::VolumeSampling,
};
use cns_edit_engine::geometry::{
    Volume,
    bvh::MeshBvh,
    primitives,
    tsdf::{self, TsdfParams},
};
use glam::{Vec2, Vec3};

const WIDTH: u32 = 256;
const HEIGHT: u32 = 192;

fn gpu(test: &str) -> Option<HeadlessGpu> {
    match adapter::headless_gpu(true).expect("wgpu device") {
        Some(gpu) => {
            println!(
                "{test}: adapter {}",
                adapter::describe(&gpu.adapter.get_info())
            );
            Some(gpu)
        }
        None => {
            cns_edit_tests::skip(test, cns_edit_tests::Needs::Gpu, "no wgpu adapter");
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

fn render_gpu(
    gpu: &HeadlessGpu,
    sampling: VolumeSampling,
    scene: &SdfScene,
    uniforms: &ViewUniforms,
    width: u32,
    height: u32,
) -> Vec<u8> {
    let mut renderer = SdfRenderer::with_sampling(&gpu.device, OffscreenTarget::FORMAT, sampling)
        .expect("pipeline");
    let target = OffscreenTarget::new(&gpu.device, width, height);
    target.render(
        &mut renderer,
        &gpu.device,
        &gpu.queue,
        Some(scene),
        uniforms,
        None,
    );
    target
        .read_rgba(&gpu.device, &gpu.queue)
        .expect("read back")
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

/// Renders `scene` on the GPU with both samplings and checks each against the reference;
/// returns the hardware-sampled image (the app's default), its camera and uniforms.
fn check_scene(name: &str, scene: &SdfScene) -> Option<(Vec<u8>, OrbitCamera, ViewUniforms)> {
    let gpu = gpu(name)?;
    let (_, _, _, c) = check_sampling(&gpu, &format!("{name}_exact"), VolumeSampling::Exact, scene);
    // The exact mode is the reference's arithmetic: only rounding differs.
    assert!(
        c.mean_abs < 0.25,
        "{name}: exact mode mean abs error {:.3}/255",
        c.mean_abs
    );
    assert!(
        c.mask_agreement >= 0.999,
        "{name}: exact mode masks agree on {:.3}%",
        100.0 * c.mask_agreement
    );
    let (image, camera, uniforms, _) = check_sampling(&gpu, name, VolumeSampling::Hardware, scene);
    Some((image, camera, uniforms))
}

fn check_sampling(
    gpu: &HeadlessGpu,
    name: &str,
    sampling: VolumeSampling,
    scene: &SdfScene,
) -> (Vec<u8>, OrbitCamera, ViewUniforms, Comparison) {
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
    let image = render_gpu(gpu, sampling, scene, &uniforms, WIDTH, HEIGHT);
    let gpu_secs = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let reference = cpu_reference::render(Some(scene), &uniforms, WIDTH, HEIGHT);
    let cpu_secs = started.elapsed().as_secs_f64();
    let hits = reference.hit.iter().filter(|&&h| h).count();
    let c = compare(&image, &reference);
    println!(
        "{name} ({sampling:?} sampling): gpu {gpu_secs:.2} s (incl. pipeline), cpu reference {cpu_secs:.2} s; {hits} hit \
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
    write_png(
        &reference_path,
        WIDTH,
        HEIGHT,
        &with_opaque_alpha(&reference.rgba),
    )
    .expect("write png");
    println!(
        "{name}: wrote {} and {}",
        path.display(),
        reference_path.display()
    );

    assert!(
        hits > (WIDTH * HEIGHT / 20) as usize,
        "{name}: the shape covers only {hits} pixels"
    );
    assert!(
        c.mean_abs < 2.0,
        "{name}: mean abs error {:.3}/255",
        c.mean_abs
    );
    assert!(
        c.within_8 >= 0.99,
        "{name}: only {:.2}% of pixels within 8/255",
        100.0 * c.within_8
    );
    assert!(
        c.mask_agreement >= 0.995,
        "{name}: hit masks agree on only {:.3}%",
        100.0 * c.mask_agreement
    );
    if std::env::var_os("KEEP_RENDERS").is_some() {
        let keep = dir.keep();
        println!("{name}: kept {}", keep.display());
    }
    (image, camera, uniforms, c)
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
    assert!(
        agreeing as f64 >= 0.97 * checked as f64,
        "{agreeing} of {checked}"
    );
}

#[test]
fn uploads_only_on_a_new_generation() {
    let Some(gpu) = gpu("uploads_only_on_a_new_generation") else {
        return;
    };
    let scene = sphere_scene();
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT).expect("pipeline");
    println!("sampling: {:?}", renderer.sampling());
    assert_eq!(renderer.uploaded_generation(), None);
    let uniforms = ViewUniforms::new(
        &OrbitCamera::default(),
        8.0,
        8.0,
        Some(&scene),
        &ViewSettings::default(),
        true,
    );
    let mut encoder = gpu.device.create_command_encoder(&Default::default());
    renderer.prepare(
        &gpu.device,
        &gpu.queue,
        &mut encoder,
        Some(&scene),
        &uniforms,
        None,
    );
    assert_eq!(renderer.uploaded_generation(), Some(scene.generation));
    let other = SdfScene::new(scene.volume.clone(), 0.1);
    renderer.prepare(
        &gpu.device,
        &gpu.queue,
        &mut encoder,
        Some(&other),
        &uniforms,
        None,
    );
    assert_eq!(renderer.uploaded_generation(), Some(other.generation));
    // No scene keeps what is uploaded; the shader is told by the uniforms' flag.
    renderer.prepare(&gpu.device, &gpu.queue, &mut encoder, None, &uniforms, None);
    assert_eq!(renderer.uploaded_generation(), Some(other.generation));
    gpu.queue.submit([encoder.finish()]);
}

#[test]
fn reduced_resolution_is_stretched_over_the_target() {
    let Some(gpu) = gpu("reduced_resolution_is_stretched_over_the_target") else {
        return;
    };
    let scene = sphere_scene();
    let camera = framed_camera(&scene, WIDTH, HEIGHT);
    let settings = ViewSettings::default();
    let half_size = [WIDTH / 2, HEIGHT / 2];
    let half = ViewUniforms::new(
        &camera,
        half_size[0] as f32,
        half_size[1] as f32,
        Some(&scene),
        &settings,
        true,
    )
    .with_hit_mask_alpha();
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT).expect("pipeline");
    let target = OffscreenTarget::new(&gpu.device, WIDTH, HEIGHT);
    target.render(
        &mut renderer,
        &gpu.device,
        &gpu.queue,
        Some(&scene),
        &half,
        Some(half_size),
    );
    let stretched = target
        .read_rgba(&gpu.device, &gpu.queue)
        .expect("read back");
    // Against the reference at half resolution, upsampled bilinearly like the blit (texel
    // centres at half-integers, clamped at the edges): only filtering precision differs.
    let small = cpu_reference::render(Some(&scene), &half, half_size[0], half_size[1]);
    let reference = upsample_bilinear(&small, WIDTH, HEIGHT);
    let c = compare(&stretched, &reference);
    println!(
        "half resolution stretched: mean |err| {:.3}/255, {:.2}% within 8/255, masks agree {:.3}%",
        c.mean_abs,
        100.0 * c.within_8,
        100.0 * c.mask_agreement
    );
    assert!(c.mean_abs < 1.0, "mean abs error {:.3}/255", c.mean_abs);
    assert!(
        c.within_8 >= 0.99,
        "only {:.2}% within 8/255",
        100.0 * c.within_8
    );
    assert!(
        c.mask_agreement >= 0.99,
        "masks agree {:.3}%",
        100.0 * c.mask_agreement
    );
}

/// `image` resized to `width` x `height` by bilinear interpolation; the hit mask follows the
/// interpolated alpha.
fn upsample_bilinear(
    image: &cpu_reference::ReferenceImage,
    width: u32,
    height: u32,
) -> cpu_reference::ReferenceImage {
    let (w, h) = (image.width as usize, image.height as usize);
    let texel = |x: usize, y: usize, c: usize| f32::from(image.rgba[4 * (y * w + x) + c]);
    let mut rgba = Vec::with_capacity((width * height * 4) as usize);
    let mut hit = Vec::with_capacity((width * height) as usize);
    for y in 0..height {
        for x in 0..width {
            let sx = ((x as f32 + 0.5) / width as f32 * w as f32 - 0.5).clamp(0.0, (w - 1) as f32);
            let sy = ((y as f32 + 0.5) / height as f32 * h as f32 - 0.5).clamp(0.0, (h - 1) as f32);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (sx - x0 as f32, sy - y0 as f32);
            for c in 0..4 {
                let top = texel(x0, y0, c) * (1.0 - fx) + texel(x1, y0, c) * fx;
                let bottom = texel(x0, y1, c) * (1.0 - fx) + texel(x1, y1, c) * fx;
                rgba.push((top * (1.0 - fy) + bottom * fy).round() as u8);
            }
            hit.push(rgba[rgba.len() - 1] > 127);
        }
    }
    cpu_reference::ReferenceImage {
        width,
        height,
        rgba,
        hit,
    }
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
    let target = OffscreenTarget::new(&gpu.device, width, height);
    for (sampling, scale) in [
        (VolumeSampling::Hardware, 1.0),
        (VolumeSampling::Hardware, 0.5),
        (VolumeSampling::Exact, 1.0),
    ] {
        let mut renderer =
            SdfRenderer::with_sampling(&gpu.device, OffscreenTarget::FORMAT, sampling)
                .expect("pipeline");
        let render_size = (scale < 1.0).then(|| {
            [
                (width as f32 * scale).ceil() as u32,
                (height as f32 * scale).ceil() as u32,
            ]
        });
        let [w, h] = render_size.unwrap_or([width, height]);
        let uniforms_at = |frame: u32| {
            // Turn the camera a little every frame, as while orbiting.
            let mut c = camera;
            c.yaw += 0.01 * frame as f32;
            ViewUniforms::new(
                &c,
                w as f32,
                h as f32,
                Some(&scene),
                &ViewSettings::default(),
                true,
            )
        };
        for frame in 0..2 {
            target.render(
                &mut renderer,
                &gpu.device,
                &gpu.queue,
                Some(&scene),
                &uniforms_at(frame),
                render_size,
            );
            wait_idle(&gpu.device).expect("gpu");
        }
        // 30 frames in 5 rounds: the machine is shared, so the best round is the number to
        // quote, the mean the one to distrust.
        let rounds = 5;
        let mut best_ms = f64::INFINITY;
        let mut best_cpu_ms = f64::INFINITY;
        let started_all = Instant::now();
        for round in 0..rounds {
            let cpu_started = process_cpu_secs();
            let started = Instant::now();
            for i in 0..frames / rounds {
                let frame = round * (frames / rounds) + i;
                target.render(
                    &mut renderer,
                    &gpu.device,
                    &gpu.queue,
                    Some(&scene),
                    &uniforms_at(frame),
                    render_size,
                );
                wait_idle(&gpu.device).expect("gpu");
            }
            let per = f64::from(frames / rounds);
            best_ms = best_ms.min(started.elapsed().as_secs_f64() * 1e3 / per);
            if let (Some(a), Some(b)) = (cpu_started, process_cpu_secs()) {
                best_cpu_ms = best_cpu_ms.min((b - a) * 1e3 / per);
            }
        }
        let mean_ms = started_all.elapsed().as_secs_f64() * 1e3 / f64::from(frames);
        println!(
            "frame_time: {width}x{height} (raymarch at {w}x{h}, {sampling:?} sampling) on {}: \
             best round {best_ms:.1} ms/frame ({:.1} fps), mean {mean_ms:.1} ms over {frames} \
             frames; best {best_cpu_ms:.1} CPU ms/frame ({} cores)",
            adapter::describe(&gpu.adapter.get_info()),
            1e3 / best_ms,
            std::thread::available_parallelism().map_or(1, usize::from),
        );
    }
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
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}
