// Upscales the viewport's reduced-resolution raymarch (see `SdfRenderer::prepare`) to the
// egui viewport with bilinear filtering.

#include "lib/fullscreen.wgsl"

@group(0) @binding(0) var source: texture_2d<f32>;
@group(0) @binding(1) var source_sampler: sampler;

@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> ScreenVertex {
    return fullscreen_vertex(index);
}

@fragment
fn fs_main(in: ScreenVertex) -> @location(0) vec4<f32> {
    let ndc = fragment_ndc(in);
    let uv = vec2<f32>(0.5 + 0.5 * ndc.x, 0.5 - 0.5 * ndc.y);
    return textureSampleLevel(source, source_sampler, uv, 0.0);
}
