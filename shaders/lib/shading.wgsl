// Lighting of the viewport: background, the shape (key + fill + hemispheric ambient, with the
// trace's ambient occlusion) and the ground grid. All colours are linear; `srgb_encode`
// turns them into display values. `viewport::cpu_reference` implements the same functions in
// Rust with the same constants: change both together (tests/tests/viewport_render.rs
// compares them).

#include "sdf.wgsl"
#include "overlay.wgsl"

// Pipeline constant: false for the pass over the whole viewport, which shades only what lies
// outside the clip box (background and ground, no trace); true for the pass over the clip
// box's pixels.
override TRACE: bool = true;

const ALBEDO: vec3<f32> = vec3<f32>(0.56, 0.45, 0.36);
const KEY_COLOR: vec3<f32> = vec3<f32>(1.0, 0.95, 0.88);
const FILL_COLOR: vec3<f32> = vec3<f32>(0.55, 0.65, 0.85);
const SKY_AMBIENT: vec3<f32> = vec3<f32>(0.14, 0.16, 0.2);
const GROUND_AMBIENT: vec3<f32> = vec3<f32>(0.05, 0.045, 0.04);
const SPECULAR: f32 = 0.18;
const SHININESS: f32 = 40.0;
const BACKGROUND_TOP: vec3<f32> = vec3<f32>(0.016, 0.018, 0.023);
const BACKGROUND_HORIZON: vec3<f32> = vec3<f32>(0.045, 0.047, 0.052);
const FLOOR_COLOR: vec3<f32> = vec3<f32>(0.03, 0.031, 0.034);
const MINOR_LINE_COLOR: vec3<f32> = vec3<f32>(0.043, 0.045, 0.049);
const MAJOR_LINE_COLOR: vec3<f32> = vec3<f32>(0.075, 0.078, 0.085);
const X_AXIS_COLOR: vec3<f32> = vec3<f32>(0.42, 0.07, 0.08);
const Z_AXIS_COLOR: vec3<f32> = vec3<f32>(0.07, 0.16, 0.45);
const MINOR_SPACING: f32 = 0.1;
const MAJOR_SPACING: f32 = 0.5;
// The grid fades out between these distances from the origin.
const GRID_FADE_START: f32 = 2.0;
const GRID_FADE_END: f32 = 7.0;
// How dark the ground gets under the shape (fully occluded: 1 - CONTACT_SHADOW).
const CONTACT_SHADOW: f32 = 0.75;

// The sRGB transfer function, with x^(1/2.4) fitted by square roots (three per channel
// instead of a pow, which llvmpipe evaluates as log2 + exp2): within 0.41/255 of the exact
// curve over [0, 1], less than half an 8-bit step.
fn srgb_encode(c: vec3<f32>) -> vec3<f32> {
    let x = clamp(c, vec3<f32>(0.0), vec3<f32>(1.0));
    let lo = 12.92 * x;
    let s1 = sqrt(x);
    let s2 = sqrt(s1);
    let s3 = sqrt(s2);
    let hi = 0.5851224 * s1 + 0.7831404 * s2 - 0.3682627 * s3;
    return select(hi, lo, x <= vec3<f32>(0.0031308));
}

fn background(dir: vec3<f32>) -> vec3<f32> {
    return mix(BACKGROUND_HORIZON, BACKGROUND_TOP, clamp(dir.y, 0.0, 1.0));
}

// Wrapped diffuse term: a soft terminator, `wrap` of the back side still lit.
fn wrap_diffuse(n: vec3<f32>, l: vec3<f32>, wrap: f32) -> f32 {
    return max((dot(n, l) + wrap) / (1.0 + wrap), 0.0);
}

// Colour of the shape's surface with unit normal `n` and occlusion `ao`, seen along `view_dir`.
fn shade_surface(n: vec3<f32>, ao: f32, view_dir: vec3<f32>) -> vec3<f32> {
    let key_dir = view.key_light.xyz;
    let key = wrap_diffuse(n, key_dir, 0.1) * view.key_light.w;
    let fill = wrap_diffuse(n, view.fill_light.xyz, 0.5) * view.fill_light.w;
    let hemi = mix(GROUND_AMBIENT, SKY_AMBIENT, 0.5 + 0.5 * n.y);
    let half_dir = normalize(key_dir - view_dir);
    let spec = SPECULAR * pow(max(dot(n, half_dir), 0.0), SHININESS) * view.key_light.w;
    let diffuse = KEY_COLOR * key * (0.5 + 0.5 * ao) + (FILL_COLOR * fill + hemi) * ao;
    return ALBEDO * diffuse + vec3<f32>(spec * ao);
}

// Coverage of grid lines every `spacing` along one coordinate, `width` the pixel footprint.
fn grid_line(coord: f32, spacing: f32, width: f32) -> f32 {
    let u = coord / spacing + 0.5;
    let dist = abs(u - floor(u) - 0.5) * spacing;
    return clamp(1.0 - dist / width, 0.0, 1.0);
}

// The ground plane at ray parameter `t`, with occlusion `ao`, composited over `behind`.
fn shade_ground(ray: Ray, t: f32, ao: f32, behind: vec3<f32>) -> vec3<f32> {
    let p = ray.origin + ray.dir * t;
    let width = max(t * view.eye.w / max(abs(ray.dir.y), 0.25), 1e-6);
    let minor_fade = 1.0 - smoothstep(0.1 * MINOR_SPACING, 0.3 * MINOR_SPACING, width);
    let minor = max(grid_line(p.x, MINOR_SPACING, width), grid_line(p.z, MINOR_SPACING, width)) * minor_fade;
    let major = max(grid_line(p.x, MAJOR_SPACING, width), grid_line(p.z, MAJOR_SPACING, width));
    var color = mix(FLOOR_COLOR, MINOR_LINE_COLOR, minor);
    color = mix(color, MAJOR_LINE_COLOR, major);
    // The line z = 0 is the x axis, x = 0 the z axis.
    color = mix(color, X_AXIS_COLOR, grid_line(p.z, 1000.0, 1.5 * width));
    color = mix(color, Z_AXIS_COLOR, grid_line(p.x, 1000.0, 1.5 * width));
    color *= 1.0 - CONTACT_SHADOW + CONTACT_SHADOW * ao;
    let fade = 1.0 - smoothstep(GRID_FADE_START, GRID_FADE_END, length(p.xz));
    // From below, only the lines, half transparent.
    let alpha = select(fade, fade * 0.5 * max(minor, major), ground_from_below(ray));
    return mix(behind, color, alpha);
}

fn ground_from_below(ray: Ray) -> bool {
    return ray.origin.y < view.volume.w;
}

// Ray parameter of the ground plane, or -1 when it is hidden or behind the camera.
fn ground_t(ray: Ray) -> f32 {
    let t = (view.volume.w - ray.origin.y) / ray.dir.y;
    return select(-1.0, t, t > 0.0 && view.flags.y == 1u && abs(ray.dir.y) > 1e-6);
}

// The colour seen along `ray` and whether it hit the shape.
struct Shaded {
    color: vec3<f32>,
    hit: bool,
}

// Branch-free like `trace_ray`: both shadings are computed, `select` keeps what is seen.
fn shade_ray(ray: Ray) -> Shaded {
    let t_ground = ground_t(ray);
    // The ground's contact occlusion, from above, under the volume, when the shape is missed.
    let g = ray.origin + ray.dir * t_ground;
    let in_clip_box = all(view.clip_min.xz <= g.xz) && all(g.xz <= view.clip_max.xz);
    let probe_ground = t_ground > 0.0 && view.flags.z == 1u && !ground_from_below(ray)
        && in_clip_box && occlusion_possible(g);
    var trace = Trace(false, -1.0, vec3<f32>(0.0, 1.0, 0.0), 1.0);
    if TRACE {
        trace = trace_ray(ray, select(-1.0, t_ground, probe_ground));
    }
    let surface = region_tint(shade_surface(trace.normal, trace.ao, ray.dir), ray.origin + ray.dir * trace.t);
    let behind = select(background(ray.dir), surface, trace.hit);
    let ground = shade_ground(ray, t_ground, select(1.0, trace.ao, !trace.hit), behind);
    let ground_visible = t_ground > 0.0 && (!trace.hit || t_ground < trace.t);
    return Shaded(select(behind, ground, ground_visible), trace.hit);
}
