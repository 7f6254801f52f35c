// Sampling and sphere tracing of the TSDF volume.
//
// Expects, declared by the entry shader: `view: ViewUniforms` (lib/camera.wgsl),
// `volume_tex: texture_3d<f32>` (n^3), `volume_sampler: sampler` (linear, clamp to edge) and
// `brick_tex: texture_3d<f32>` (R32Float, bricks^3). Both textures hold the CPU arrays as they
// are, x-major (z fastest), so texel (x, y, z) is cell (k, j, i) and every lookup swizzles
// with `.zyx`.
//
// The whole trace (march, bisection, gradient, occlusion) is one loop around one
// `sdf_sample`: SIMD rasterisers such as llvmpipe run every call site for all lanes, so one
// site per iteration, shared by lanes in different phases, costs least; GPUs diverge less.
// `viewport::cpu_reference` computes the same samples in the same order, phase by phase.

#include "camera.wgsl"

// Pipeline constant: true = textureLoad and trilinear interpolation here, bit for bit the
// arithmetic of `Volume::sample` and the CPU reference (R32Float needs no filtering); false =
// one hardware-filtered sample (a filterable format: R32Float with FLOAT32_FILTERABLE, or
// R16Float).
override MANUAL_TRILINEAR: bool = false;

// Beyond the exit of a skipped empty brick, so the next sample lies in the next brick.
const SKIP_EPSILON: f32 = 1e-4;
// Bisection steps after a sign change (the bracket shrinks 2^3-fold), followed by the zero
// of the line through the bracket's ends.
const REFINE_STEPS: u32 = 3u;
// Gradient samples at the hit: the corners (1,-1,-1), (-1,-1,1), (-1,1,-1), (1,1,1) of a
// tetrahedron one voxel across per axis (the sum of d(p + e v) v is the gradient up to a
// factor, as central differences, with 4 samples instead of 6).
const NORMAL_SAMPLES: u32 = 4u;
// Occlusion probes along the normal, AO_STEP apart (the last below the truncation).
const AO_SAMPLES: u32 = 4u;
const AO_STEP: f32 = 0.02;
const AO_FALLOFF: f32 = 0.6;
const AO_STRENGTH: f32 = 6.0;

const PHASE_MARCH: u32 = 0u;
const PHASE_REFINE: u32 = 1u;
const PHASE_NORMAL: u32 = 2u;
const PHASE_OCCLUSION: u32 = 3u;

fn sdf_cell(c: vec3<i32>) -> f32 {
    return textureLoad(volume_tex, c.zyx, 0).x;
}

// Trilinear interpolation at world point `p`, clamped to the grid (as `Volume::sample`).
fn sdf_sample_manual(p: vec3<f32>) -> f32 {
    let n = view.volume.x;
    let g = clamp((p + vec3<f32>(1.0)) / view.volume.y - vec3<f32>(0.5), vec3<f32>(0.0), vec3<f32>(n - 1.0));
    let g0 = floor(g);
    let f = g - g0;
    let i0 = vec3<i32>(g0);
    let i1 = min(i0 + vec3<i32>(1), vec3<i32>(i32(n) - 1));
    let c00 = mix(sdf_cell(vec3<i32>(i0.x, i0.y, i0.z)), sdf_cell(vec3<i32>(i1.x, i0.y, i0.z)), f.x);
    let c10 = mix(sdf_cell(vec3<i32>(i0.x, i1.y, i0.z)), sdf_cell(vec3<i32>(i1.x, i1.y, i0.z)), f.x);
    let c01 = mix(sdf_cell(vec3<i32>(i0.x, i0.y, i1.z)), sdf_cell(vec3<i32>(i1.x, i0.y, i1.z)), f.x);
    let c11 = mix(sdf_cell(vec3<i32>(i0.x, i1.y, i1.z)), sdf_cell(vec3<i32>(i1.x, i1.y, i1.z)), f.x);
    return mix(mix(c00, c10, f.y), mix(c01, c11, f.y), f.z);
}

// The field at world point `p`. Cell centres sit at texel centres: uvw = (p + 1) / 2.
fn sdf_sample(p: vec3<f32>) -> f32 {
    if MANUAL_TRILINEAR {
        return sdf_sample_manual(p);
    }
    let uvw = ((p + vec3<f32>(1.0)) * 0.5).zyx;
    return textureSampleLevel(volume_tex, volume_sampler, uvw, 0.0).x;
}

// The brick containing `p`, clamped to the brick grid.
fn brick_of(p: vec3<f32>) -> vec3<f32> {
    let last = view.march.y - 1.0;
    return clamp(floor((p + vec3<f32>(1.0)) / view.march.x), vec3<f32>(0.0), vec3<f32>(last));
}

// Skip distance of the brick containing `p`: negative when it may hold surface, else a
// distance from any of its points that stays clear of the surface.
fn brick_skip(p: vec3<f32>) -> f32 {
    return textureLoad(brick_tex, vec3<i32>(brick_of(p)).zyx, 0).x;
}

// Corner `k` (0..4) of the gradient tetrahedron (see NORMAL_SAMPLES).
fn tetrahedron_corner(k: u32) -> vec3<f32> {
    let plus = vec3<bool>(k == 0u || k == 3u, k >= 2u, k == 1u || k == 3u);
    return select(vec3<f32>(-1.0), vec3<f32>(1.0), plus);
}

// Whether occlusion probes from `p` can see the surface: false when `p`'s brick is so far
// from it that every probe (and the cells it interpolates) lies beyond the truncation.
fn occlusion_possible(p: vec3<f32>) -> bool {
    return brick_skip(p) < 2.0 * AO_STEP * f32(AO_SAMPLES) + 2.0 * view.volume.y;
}

// What is known about a ray's shape hit.
struct Trace {
    // Whether the ray crossed the surface.
    hit: bool,
    // Ray parameter of the hit.
    t: f32,
    // Unit normal at the hit (tetrahedral differences of the field).
    normal: vec3<f32>,
    // Ambient occlusion at the hit or, without a hit, at the ground point (1 = open).
    ao: f32,
}

// Traces `ray` through the clip box (the shape's bounds within [-1, 1]^3): sphere tracing (step max(sdf, min step)) that first jumps
// over empty bricks, bisection of the first sign change, the gradient at the hit and ambient
// occlusion there. Without a hit, the occlusion is probed at `ray(ground_ao_t)` with normal +Y
// when `ground_ao_t >= 0`.
//
// Every iteration takes one sample at `base + axis * s`, chosen by the lane's phase. The
// body is branch-free apart from the two exits: llvmpipe runs both sides of every branch
// under a mask, and each assignment inside one costs a masked store, so state changes are
// `select`s.
fn trace_ray(ray: Ray, ground_ao_t: f32) -> Trace {
    var out = Trace(false, -1.0, vec3<f32>(0.0, 1.0, 0.0), 1.0);
    let inv_dir = safe_inverse(ray.dir);
    let span = ray_box(ray.origin, inv_dir, view.clip_min.xyz, view.clip_max.xyz);
    let has_volume = view.flags.z == 1u;
    var t = select(1.0, max(span.x, 0.0), has_volume);
    let t_max = select(0.0, span.y, has_volume);
    let max_steps = u32(view.march.w);
    let eps = view.volume.y;
    let brick_size = view.march.x;
    var phase = PHASE_MARCH;
    var steps = 0u;
    var t_prev = t;
    // The field at t_prev, -1 where it was not sampled (start, brick exits).
    var d_prev = -1.0;
    var lo = 0.0;
    var hi = 0.0;
    var d_lo = -1.0;
    var d_hi = 0.0;
    var k = 0u;
    var p_hit = vec3<f32>(0.0);
    var grad = vec3<f32>(0.0);
    var ao_point = ray.origin + ray.dir * ground_ao_t;
    var ao_normal = vec3<f32>(0.0, 1.0, 0.0);
    var occlusion = 0.0;
    var weight = 1.0;
    loop {
        // Marching lanes that left the box or ran out of steps missed the shape: they end,
        // or go on to probe the ground's occlusion.
        let marching = phase == PHASE_MARCH;
        let missed = marching && (t > t_max || steps >= max_steps);
        if missed && ground_ao_t < 0.0 {
            break;
        }
        phase = select(phase, PHASE_OCCLUSION, missed);
        k = select(k, 0u, missed);

        // Marching lanes in an empty brick jump past it (no surface within `skip` of p, nor
        // anywhere in the brick) and sample where they land.
        let march_now = marching && !missed;
        steps += select(0u, 1u, march_now);
        let brick = brick_of(ray.origin + ray.dir * t);
        let skip = textureLoad(brick_tex, vec3<i32>(brick).zyx, 0).x;
        let lo_corner = brick * brick_size - vec3<f32>(1.0);
        let exit = ray_box(ray.origin, inv_dir, lo_corner, lo_corner + vec3<f32>(brick_size)).y;
        let skipping = march_now && skip >= 0.0;
        let t_exit = max(t + skip, exit);
        t_prev = select(t_prev, t_exit, skipping);
        d_prev = select(d_prev, -1.0, skipping);
        t = select(t, t_exit + SKIP_EPSILON, skipping);

        // This iteration's sample.
        let sampled = phase;
        let refining = sampled == PHASE_REFINE;
        let normal_step = sampled == PHASE_NORMAL;
        let occluding = sampled == PHASE_OCCLUSION;
        let corner = tetrahedron_corner(k);
        var base = select(ray.origin, p_hit, normal_step);
        base = select(base, ao_point, occluding);
        var axis = select(ray.dir, corner, normal_step);
        axis = select(axis, ao_normal, occluding);
        var s = select(t, 0.5 * (lo + hi), refining);
        s = select(s, eps, normal_step);
        s = select(s, AO_STEP * f32(k + 1u), occluding);
        let d = sdf_sample(base + axis * s);
        let k_next = k + 1u;

        // March: a sign change starts the bisection, else a sphere-tracing step.
        let stepped = march_now && (!skipping || t <= t_max);
        let crossing = stepped && d < 0.0;
        let advancing = stepped && d >= 0.0;
        lo = select(lo, t_prev, crossing);
        d_lo = select(d_lo, d_prev, crossing);
        hi = select(hi, t, crossing);
        d_hi = select(d_hi, d, crossing);
        t_prev = select(t_prev, t, advancing);
        d_prev = select(d_prev, d, advancing);
        t = select(t, t + max(d, view.march.z), advancing);

        // Bisection, then the zero of the line through the bracket's ends (the midpoint when
        // the field at its start is unknown).
        let inside = refining && d < 0.0;
        let outside = refining && d >= 0.0;
        hi = select(hi, s, inside);
        d_hi = select(d_hi, d, inside);
        lo = select(lo, s, outside);
        d_lo = select(d_lo, d, outside);
        let refined = refining && k_next == REFINE_STEPS;
        let t_hit = select(0.5 * (lo + hi), lo + (hi - lo) * (d_lo / (d_lo - d_hi)), d_lo >= 0.0);
        out.hit = out.hit || refined;
        out.t = select(out.t, t_hit, refined);
        p_hit = select(p_hit, ray.origin + ray.dir * t_hit, refined);

        // Gradient by tetrahedral differences.
        grad = select(grad, grad + corner * d, normal_step);
        let gradient_done = normal_step && k_next == NORMAL_SAMPLES;
        let len = length(grad);
        let normal = select(vec3<f32>(0.0, 1.0, 0.0), grad / max(len, 1e-30), len >= 1e-12);
        out.normal = select(out.normal, normal, gradient_done);
        ao_point = select(ao_point, p_hit, gradient_done);
        ao_normal = select(ao_normal, normal, gradient_done);

        // Occlusion probes.
        occlusion = select(occlusion, occlusion + max(s - d, 0.0) * weight, occluding);
        weight = select(weight, weight * AO_FALLOFF, occluding);
        let occluded = occluding && k_next == AO_SAMPLES;
        out.ao = select(out.ao, clamp(1.0 - AO_STRENGTH * occlusion, 0.0, 1.0), occluded);

        phase = select(phase, PHASE_REFINE, crossing);
        phase = select(phase, PHASE_NORMAL, refined);
        phase = select(phase, PHASE_OCCLUSION, gradient_done);
        k = select(k_next, 0u, crossing || refined || gradient_done);
        if occluded {
            break;
        }
    }
    return out;
}
