// The SDF viewport. Two draws with this module: the full-screen triangle (pipeline constant
// TRACE = false) shades background and ground everywhere; then the back faces of the clip
// box (TRACE = true) raymarch the TSDF where a ray can meet the shape or its contact
// occlusion. Both compute the same function of the pixel: outside the box the trace has
// nothing to find. The mesh mode draws its meshes over the first pass alone, so that pass
// must shade every pixel. Rust side: app/src/viewport/renderer.rs and uniforms.rs.

#include "lib/shading.wgsl"
#include "lib/fullscreen.wgsl"

@group(0) @binding(0) var<uniform> view: ViewUniforms;
@group(0) @binding(1) var volume_tex: texture_3d<f32>;
@group(0) @binding(2) var brick_tex: texture_3d<f32>;
@group(0) @binding(3) var volume_sampler: sampler;
@group(0) @binding(4) var mask_tex: texture_3d<f32>;

@vertex
fn vs_fullscreen(@builtin(vertex_index) index: u32) -> ScreenVertex {
    return fullscreen_vertex(index);
}

@vertex
fn vs_clip_box(@builtin(vertex_index) index: u32) -> ScreenVertex {
    return box_vertex(index, view.clip_min.xyz, view.clip_max.xyz, view.clip_from_world);
}

@fragment
fn fs_main(in: ScreenVertex) -> @location(0) vec4<f32> {
    let shaded = shade_ray(primary_ray(view.world_from_clip, fragment_ndc(in)));
    let color = select(shaded.color, srgb_encode(shaded.color), view.flags.x == 1u);
    let alpha = select(1.0, 0.0, view.flags.w == 1u && !shaded.hit);
    return vec4<f32>(color, alpha);
}
