//! Viewport frame time while orbiting (issue 18 item 5): the editor's default shape (the demo
//! bench as a 128^3 TSDF, the document the editor opens on) rendered by the viewport's own
//! renderer into a 1280 x 800 offscreen target on the adapter the tests use (the CPU one,
//! lavapipe / llvmpipe, where there is one: what a machine without a GPU gets), the camera
//! turning 3 degrees a frame. Each frame is waited for, so the time is what a frame costs.
//! Printed: milliseconds per frame and frames per second at full resolution, and at the
//! reduced resolution the editor uses while the camera moves on the CPU adapter (half per
//! axis, `ViewSettings::moving_render_scale`, stretched to the target). Goal: >= 30 fps while
//! orbiting. A benchmark, not a test: `cargo bench -p cns-edit --bench viewport`
//! (`-- --frames N`, default 60).

use std::sync::Arc;
use std::time::Instant;

use cns_edit_app::editor::default_shape_of;
use cns_edit_app::viewport::camera::ORBIT_RADIANS_PER_POINT;
use cns_edit_app::viewport::{
    OffscreenTarget, OrbitCamera, SdfRenderer, SdfScene, ViewSettings, ViewUniforms, adapter,
    offscreen::wait_idle,
};
use cns_edit_engine::data::representation::RepresentationConfig;
use glam::Vec2;

const WIDTH: u32 = 1280;
const HEIGHT: u32 = 800;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(60);
    let Some(gpu) = adapter::headless_gpu(true)? else {
        println!("no wgpu adapter: nothing to measure");
        return Ok(());
    };
    let params = RepresentationConfig::default().tsdf_params(128);
    let volume = default_shape_of("bench", &params)?;
    let scene = SdfScene::new(Arc::new(volume), params.truncation);
    let mut renderer = SdfRenderer::new(&gpu.device, OffscreenTarget::FORMAT)?;
    let target = OffscreenTarget::new(&gpu.device, WIDTH, HEIGHT);
    let settings = ViewSettings::default();
    println!(
        "adapter {}; {WIDTH} x {HEIGHT}; the default bench at 128^3; {frames} frames per row, \
         3 degrees apart",
        adapter::describe(&gpu.adapter.get_info())
    );
    println!("{:<34} {:>10} {:>8}", "render", "ms/frame", "fps");
    for (label, scale) in [
        ("full resolution", 1.0f32),
        ("while moving (0.5 per axis)", 0.5),
    ] {
        let mut camera = OrbitCamera::default();
        let (lo, hi) = scene.bounds.expect("the bench has a surface");
        camera.frame(lo, hi, WIDTH as f32 / HEIGHT as f32);
        let size = [
            ((WIDTH as f32 * scale).round() as u32).max(1),
            ((HEIGHT as f32 * scale).round() as u32).max(1),
        ];
        let render = |camera: &OrbitCamera, renderer: &mut SdfRenderer| -> anyhow::Result<()> {
            let uniforms = ViewUniforms::new(
                camera,
                size[0] as f32,
                size[1] as f32,
                Some(&scene),
                &settings,
                true,
            );
            let reduced = (scale < 1.0).then_some(size);
            target.render(
                renderer,
                &gpu.device,
                &gpu.queue,
                Some(&scene),
                &uniforms,
                reduced,
            );
            wait_idle(&gpu.device)
        };
        // The first frame uploads the volume and builds the pipelines: not counted.
        render(&camera, &mut renderer)?;
        let mut times = Vec::with_capacity(frames);
        for _ in 0..frames {
            camera.orbit(Vec2::new(3f32.to_radians() / ORBIT_RADIANS_PER_POINT, 0.0));
            let start = Instant::now();
            render(&camera, &mut renderer)?;
            times.push(start.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        println!(
            "{label:<34} {:>10.1} {:>8.1}   (best {:.1} ms, worst {:.1} ms)",
            median * 1e3,
            1.0 / median,
            times[0] * 1e3,
            times[times.len() - 1] * 1e3
        );
    }
    Ok(())
}
