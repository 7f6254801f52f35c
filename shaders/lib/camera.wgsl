// View uniforms and primary-ray generation, shared by the viewport's entry shaders.
//
// `ViewUniforms` mirrors `ViewUniforms` in app/src/viewport/uniforms.rs field by field
// (tests/tests/shaders.rs checks that both have the same size). Rays come from the inverse
// view-projection only, exactly like `viewport::camera::ray_from_ndc` on the CPU, so picking
// and the rendered image agree.

struct ViewUniforms {
    // Inverse of the view-projection (clip space -> world), column-major; depth in [0, 1].
    world_from_clip: mat4x4<f32>,
    // The view-projection (world -> clip space).
    clip_from_world: mat4x4<f32>,
    // xyz: camera position in world; w: world size of one pixel at unit distance.
    eye: vec4<f32>,
    // xyz: unit vector towards the key light; w: its intensity.
    key_light: vec4<f32>,
    // xyz: unit vector towards the fill light; w: its intensity.
    fill_light: vec4<f32>,
    // x: cells per axis n, y: voxel size 2/n, z: truncation, w: ground plane height.
    volume: vec4<f32>,
    // x: brick edge in world units, y: bricks per axis, z: minimum march step, w: max steps.
    march: vec4<f32>,
    // x: 1 = encode sRGB in the shader (non-sRGB target), y: 1 = draw the ground grid,
    // z: 1 = a volume is bound, w: 1 = alpha carries the hit mask (tests), else alpha = 1.
    flags: vec4<u32>,
    // The box rays are clipped to (xyz; the shape's bounds within [-1, 1]^3), lower corner;
    // w: cells per axis of the painted-region mask (lib/overlay.wgsl), 0 = no region.
    clip_min: vec4<f32>,
    // Its upper corner.
    clip_max: vec4<f32>,
}

struct Ray {
    origin: vec3<f32>,
    dir: vec3<f32>,
}

// The world point at normalised device coordinates `ndc` and clip depth `depth`.
fn unproject(world_from_clip: mat4x4<f32>, ndc: vec2<f32>, depth: f32) -> vec3<f32> {
    let h = world_from_clip * vec4<f32>(ndc, depth, 1.0);
    return h.xyz / h.w;
}

// The primary ray through `ndc`: from the near plane towards the far plane.
fn primary_ray(world_from_clip: mat4x4<f32>, ndc: vec2<f32>) -> Ray {
    let near = unproject(world_from_clip, ndc, 0.0);
    let far = unproject(world_from_clip, ndc, 1.0);
    return Ray(near, normalize(far - near));
}

// 1 / d with components of magnitude below 1e-9 replaced by 1e-9 (axis-parallel rays).
fn safe_inverse(d: vec3<f32>) -> vec3<f32> {
    return 1.0 / select(d, vec3<f32>(1e-9), abs(d) < vec3<f32>(1e-9));
}

// Entry and exit ray parameters of the box [lo, hi]; the ray misses it when x > y.
fn ray_box(origin: vec3<f32>, inv_dir: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>) -> vec2<f32> {
    let t0 = (lo - origin) * inv_dir;
    let t1 = (hi - origin) * inv_dir;
    let t_near = min(t0, t1);
    let t_far = max(t0, t1);
    return vec2<f32>(max(max(t_near.x, t_near.y), t_near.z), min(min(t_far.x, t_far.y), t_far.z));
}
