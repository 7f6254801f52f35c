// Editor overlays drawn inside the raymarch: the painted region, a voxel mask tinting the
// surface where it is set.
//
// Expects, declared by the entry shader: `view: ViewUniforms` (lib/camera.wgsl) and
// `mask_tex: texture_3d<f32>` (R8Unorm, m^3 cells over [-1, 1]^3, x-major like the TSDF, so
// texel (x, y, z) is cell (k, j, i) and lookups swizzle with `.zyx`). `view.clip_min.w` is m,
// 0 when no region is painted (a 1^3 placeholder is bound then).

#include "camera.wgsl"

// Linear colour of the painted region and how strongly it tints the surface.
const REGION_COLOR: vec3<f32> = vec3<f32>(1.0, 0.35, 0.08);
const REGION_TINT: f32 = 0.6;

// `color` of the surface at world point `p`, tinted where `p`'s mask cell is painted.
fn region_tint(color: vec3<f32>, p: vec3<f32>) -> vec3<f32> {
    let m = view.clip_min.w;
    let last = i32(max(m, 1.0)) - 1;
    let cell = clamp(vec3<i32>(floor((p + vec3<f32>(1.0)) * 0.5 * m)), vec3<i32>(0), vec3<i32>(last));
    let painted = textureLoad(mask_tex, cell.zyx, 0).x * select(0.0, 1.0, m > 0.5);
    return mix(color, REGION_COLOR, REGION_TINT * painted);
}
