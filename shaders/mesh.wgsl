// The viewport's mesh mode: the engine's streamed preview meshes (one per optimisation step)
// drawn as lit triangles with a depth buffer, over the background pass of raymarch.wgsl.
// It shares the raymarch's bind group (same bindings, so the same layout) and its lighting
// (`shade_surface`), so a preview looks like the raymarched shape it replaces.
// Rust side: app/src/viewport/renderer.rs (`MeshPreview`).

#include "lib/shading.wgsl"

@group(0) @binding(0) var<uniform> view: ViewUniforms;
@group(0) @binding(1) var volume_tex: texture_3d<f32>;
@group(0) @binding(2) var brick_tex: texture_3d<f32>;
@group(0) @binding(3) var volume_sampler: sampler;
@group(0) @binding(4) var mask_tex: texture_3d<f32>;

struct MeshVertex {
    @builtin(position) position: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
}

@vertex
fn vs_mesh(@location(0) position: vec3<f32>, @location(1) normal: vec3<f32>) -> MeshVertex {
    var out: MeshVertex;
    out.position = view.clip_from_world * vec4<f32>(position, 1.0);
    out.world = position;
    out.normal = normal;
    return out;
}

@fragment
fn fs_mesh(in: MeshVertex) -> @location(0) vec4<f32> {
    let view_dir = normalize(in.world - view.eye.xyz);
    // Interpolated normals turn slightly away from the camera near silhouettes (and open
    // previews show back faces): drop the part pointing away, so those pixels are shaded
    // like the raymarch's grazing surface instead of being flipped into a bright rim.
    var n = normalize(in.normal);
    n = normalize(n - view_dir * max(dot(n, view_dir) + 0.05, 0.0));
    let color = region_tint(shade_surface(n, 1.0, view_dir), in.world);
    return vec4<f32>(select(color, srgb_encode(color), view.flags.x == 1u), 1.0);
}
