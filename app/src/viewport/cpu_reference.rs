//! A CPU port of `shaders/raymarch.wgsl`: the reference that the GPU image is
//! compared against in `tests/tests/viewport_render.rs`, and a readable statement of what the
//! shader computes. Same constants, same samples in the same order, f32 throughout: the
//! shader runs the phases of a trace (march, bisection, gradient, occlusion) as one loop,
//! this file one after the other. The shader's exact mode (`MANUAL_TRILINEAR`) samples like
//! [`sdf_sample`]; its hardware-filtered mode differs by the filtering's precision.

use cns_edit_engine::geometry::Volume;
use glam::{Vec2, Vec3};

use super::camera::ray_from_ndc;
use super::scene::SdfScene;
use super::uniforms::ViewUniforms;

const SKIP_EPSILON: f32 = 1e-4;
const REFINE_STEPS: usize = 3;
const AO_SAMPLES: usize = 4;
/// The gradient's sample directions (`tetrahedron_corner` in the shader).
const TETRAHEDRON: [Vec3; 4] = [
    Vec3::new(1.0, -1.0, -1.0),
    Vec3::new(-1.0, -1.0, 1.0),
    Vec3::new(-1.0, 1.0, -1.0),
    Vec3::new(1.0, 1.0, 1.0),
];
const AO_STEP: f32 = 0.02;
const AO_FALLOFF: f32 = 0.6;
const AO_STRENGTH: f32 = 6.0;

const ALBEDO: Vec3 = Vec3::new(0.56, 0.45, 0.36);
const KEY_COLOR: Vec3 = Vec3::new(1.0, 0.95, 0.88);
const FILL_COLOR: Vec3 = Vec3::new(0.55, 0.65, 0.85);
const SKY_AMBIENT: Vec3 = Vec3::new(0.14, 0.16, 0.2);
const GROUND_AMBIENT: Vec3 = Vec3::new(0.05, 0.045, 0.04);
const SPECULAR: f32 = 0.18;
const SHININESS: f32 = 40.0;
const BACKGROUND_TOP: Vec3 = Vec3::new(0.016, 0.018, 0.023);
const BACKGROUND_HORIZON: Vec3 = Vec3::new(0.045, 0.047, 0.052);
const FLOOR_COLOR: Vec3 = Vec3::new(0.03, 0.031, 0.034);
const MINOR_LINE_COLOR: Vec3 = Vec3::new(0.043, 0.045, 0.049);
const MAJOR_LINE_COLOR: Vec3 = Vec3::new(0.075, 0.078, 0.085);
const X_AXIS_COLOR: Vec3 = Vec3::new(0.42, 0.07, 0.08);
const Z_AXIS_COLOR: Vec3 = Vec3::new(0.07, 0.16, 0.45);
const MINOR_SPACING: f32 = 0.1;
const MAJOR_SPACING: f32 = 0.5;
const GRID_FADE_START: f32 = 2.0;
const GRID_FADE_END: f32 = 7.0;
const CONTACT_SHADOW: f32 = 0.75;

/// A rendered image: RGBA8 rows top to bottom, and which pixels hit the shape.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 4` bytes; alpha as the shader writes it.
    pub rgba: Vec<u8>,
    /// Per pixel, whether its ray hit the shape.
    pub hit: Vec<bool>,
}

/// Renders `width` x `height` pixels as the shader would with `uniforms` and `scene` bound.
pub fn render(
    scene: Option<&SdfScene>,
    uniforms: &ViewUniforms,
    width: u32,
    height: u32,
) -> ReferenceImage {
    let tracer = Tracer { u: uniforms, scene };
    let size = Vec2::new(width as f32, height as f32);
    let world_from_clip = uniforms.world_from_clip();
    let mut rgba = Vec::with_capacity((width * height * 4) as usize);
    let mut hit = Vec::with_capacity((width * height) as usize);
    for y in 0..height {
        for x in 0..width {
            let pixel = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            let ndc = super::camera::ndc_from_pixel(pixel, size);
            let (origin, dir) = ray_from_ndc(world_from_clip, ndc);
            let shaded = tracer.shade_ray(Ray { origin, dir });
            let mut color = shaded.color;
            if uniforms.flags[0] == 1 {
                color = srgb_encode(color);
            }
            let alpha = if uniforms.flags[3] == 1 && !shaded.hit {
                0.0
            } else {
                1.0
            };
            for c in [color.x, color.y, color.z, alpha] {
                rgba.push(unorm8(c));
            }
            hit.push(shaded.hit);
        }
    }
    ReferenceImage {
        width,
        height,
        rgba,
        hit,
    }
}

/// The shader's `primary_ray` + `march` for one ray: the hit's ray parameter, if any. Useful
/// for picking consistent with the image.
pub fn trace(scene: &SdfScene, uniforms: &ViewUniforms, origin: Vec3, dir: Vec3) -> Option<f32> {
    let tracer = Tracer {
        u: uniforms,
        scene: Some(scene),
    };
    tracer.hit_t(Ray { origin, dir })
}

/// Float to 8-bit unorm as GPUs store it (round to nearest).
pub fn unorm8(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// sRGB transfer function of linear `c`, clamped to [0, 1], as the shader computes it: the
/// power 1/2.4 fitted by square roots, within 0.41/255 of the exact curve (see the test).
pub fn srgb_encode(c: Vec3) -> Vec3 {
    let f = |x: f32| {
        let x = x.clamp(0.0, 1.0);
        if x <= 0.0031308 {
            12.92 * x
        } else {
            let s1 = x.sqrt();
            let s2 = s1.sqrt();
            let s3 = s2.sqrt();
            0.585_122_4 * s1 + 0.783_140_4 * s2 - 0.368_262_7 * s3
        }
    };
    Vec3::new(f(c.x), f(c.y), f(c.z))
}

#[derive(Clone, Copy)]
struct Ray {
    origin: Vec3,
    dir: Vec3,
}

struct Shaded {
    color: Vec3,
    hit: bool,
}

fn safe_inverse(d: Vec3) -> Vec3 {
    let f = |x: f32| if x.abs() < 1e-9 { 1e-9 } else { x };
    Vec3::ONE / Vec3::new(f(d.x), f(d.y), f(d.z))
}

fn ray_box(origin: Vec3, inv_dir: Vec3, lo: Vec3, hi: Vec3) -> Vec2 {
    let t0 = (lo - origin) * inv_dir;
    let t1 = (hi - origin) * inv_dir;
    let t_near = t0.min(t1);
    let t_far = t0.max(t1);
    Vec2::new(t_near.max_element(), t_far.min_element())
}

fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

fn mix3(a: Vec3, b: Vec3, t: f32) -> Vec3 {
    a * (1.0 - t) + b * t
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Trilinear sample of `volume` at `p`, as `sdf_sample` in `shaders/lib/sdf.wgsl`.
pub fn sdf_sample(volume: &Volume, p: Vec3) -> f32 {
    let n = volume.n as f32;
    let g = ((p + Vec3::ONE) / volume.voxel_size() - Vec3::splat(0.5))
        .clamp(Vec3::ZERO, Vec3::splat(n - 1.0));
    let g0 = g.floor();
    let f = g - g0;
    let i0 = g0.as_ivec3();
    let last = volume.n as i32 - 1;
    let i1 = (i0 + 1).min(glam::IVec3::splat(last));
    let cell = |x: i32, y: i32, z: i32| volume.get(x as usize, y as usize, z as usize);
    let c00 = mix(cell(i0.x, i0.y, i0.z), cell(i1.x, i0.y, i0.z), f.x);
    let c10 = mix(cell(i0.x, i1.y, i0.z), cell(i1.x, i1.y, i0.z), f.x);
    let c01 = mix(cell(i0.x, i0.y, i1.z), cell(i1.x, i0.y, i1.z), f.x);
    let c11 = mix(cell(i0.x, i1.y, i1.z), cell(i1.x, i1.y, i1.z), f.x);
    mix(mix(c00, c10, f.y), mix(c01, c11, f.y), f.z)
}

struct Tracer<'a> {
    u: &'a ViewUniforms,
    scene: Option<&'a SdfScene>,
}

impl Tracer<'_> {
    fn sdf(&self, p: Vec3) -> f32 {
        match self.scene {
            Some(scene) => sdf_sample(&scene.volume, p),
            None => self.u.volume[2],
        }
    }

    fn brick_of(&self, p: Vec3) -> Vec3 {
        let last = self.u.march[1] - 1.0;
        ((p + Vec3::ONE) / self.u.march[0])
            .floor()
            .clamp(Vec3::ZERO, Vec3::splat(last))
    }

    fn brick_skip(&self, p: Vec3) -> f32 {
        let Some(scene) = self.scene else {
            return super::scene::NO_SURFACE_SKIP;
        };
        let b = self.brick_of(p).as_uvec3();
        let nb = scene.bricks.bricks_per_axis;
        scene.bricks.skip[(b.x as usize * nb + b.y as usize) * nb + b.z as usize]
    }

    fn brick_exit(&self, ray: Ray, inv_dir: Vec3, p: Vec3) -> f32 {
        let lo = self.brick_of(p) * self.u.march[0] - Vec3::ONE;
        let hi = lo + Vec3::splat(self.u.march[0]);
        ray_box(ray.origin, inv_dir, lo, hi).y
    }

    /// Bisection of `[lo, hi]` (field `d_lo >= 0` at lo, or -1 when not sampled, `d_hi < 0`
    /// at hi), then the zero of the line through the bracket's ends (its midpoint if `d_lo`
    /// is unknown).
    fn refine_hit(&self, ray: Ray, t_lo: f32, d_lo: f32, t_hi: f32, d_hi: f32) -> f32 {
        let (mut lo, mut hi, mut d_lo, mut d_hi) = (t_lo, t_hi, d_lo, d_hi);
        for _ in 0..REFINE_STEPS {
            let mid = 0.5 * (lo + hi);
            let d = self.sdf(ray.origin + ray.dir * mid);
            if d < 0.0 {
                hi = mid;
                d_hi = d;
            } else {
                lo = mid;
                d_lo = d;
            }
        }
        if d_lo >= 0.0 {
            lo + (hi - lo) * (d_lo / (d_lo - d_hi))
        } else {
            0.5 * (lo + hi)
        }
    }

    fn march(&self, ray: Ray, t_min: f32, t_max: f32) -> f32 {
        let inv_dir = safe_inverse(ray.dir);
        let max_steps = self.u.march[3] as u32;
        let mut t = t_min;
        let mut t_prev = t_min;
        // The field at t_prev, -1 where it was not sampled (start, brick exits).
        let mut d_prev = -1.0;
        for _ in 0..max_steps {
            if t > t_max {
                return -1.0;
            }
            let p = ray.origin + ray.dir * t;
            let skip = self.brick_skip(p);
            if skip >= 0.0 {
                // Jump over the empty brick, then sample where we land.
                let t_exit = (t + skip).max(self.brick_exit(ray, inv_dir, p));
                t_prev = t_exit;
                d_prev = -1.0;
                t = t_exit + SKIP_EPSILON;
                if t > t_max {
                    return -1.0;
                }
            }
            let d = self.sdf(ray.origin + ray.dir * t);
            if d < 0.0 {
                return self.refine_hit(ray, t_prev, d_prev, t, d);
            }
            t_prev = t;
            d_prev = d;
            t += d.max(self.u.march[2]);
        }
        -1.0
    }

    /// The shader's `occlusion_possible`.
    fn occlusion_possible(&self, p: Vec3) -> bool {
        self.brick_skip(p) < 2.0 * AO_STEP * AO_SAMPLES as f32 + 2.0 * self.u.volume[1]
    }

    fn hit_t(&self, ray: Ray) -> Option<f32> {
        if self.u.flags[2] != 1 {
            return None;
        }
        let inv_dir = safe_inverse(ray.dir);
        let clip_min = Vec3::from_slice(&self.u.clip_min[..3]);
        let clip_max = Vec3::from_slice(&self.u.clip_max[..3]);
        let span = ray_box(ray.origin, inv_dir, clip_min, clip_max);
        let t0 = span.x.max(0.0);
        if t0 > span.y {
            return None;
        }
        let t = self.march(ray, t0, span.y);
        (t >= 0.0).then_some(t)
    }

    /// The shader's tetrahedral gradient: the sum of `d(p + e v) v` over the corners `v` of
    /// a tetrahedron, in the shader's order.
    fn normal(&self, p: Vec3) -> Vec3 {
        let e = self.u.volume[1];
        let g = TETRAHEDRON
            .iter()
            .fold(Vec3::ZERO, |g, &v| g + v * self.sdf(p + v * e));
        let len = g.length();
        if len >= 1e-12 { g / len } else { Vec3::Y }
    }

    fn ambient_occlusion(&self, p: Vec3, n: Vec3) -> f32 {
        let mut occlusion = 0.0;
        let mut weight = 1.0;
        for k in 0..AO_SAMPLES {
            let h = AO_STEP * (k + 1) as f32;
            let d = self.sdf(p + n * h);
            occlusion += (h - d).max(0.0) * weight;
            weight *= AO_FALLOFF;
        }
        (1.0 - AO_STRENGTH * occlusion).clamp(0.0, 1.0)
    }

    /// The shader's `trace_ray`, phase by phase.
    fn trace_ray(&self, ray: Ray, ground_ao_t: f32) -> Trace {
        match self.hit_t(ray) {
            Some(t) => {
                let p = ray.origin + ray.dir * t;
                let normal = self.normal(p);
                Trace {
                    hit: true,
                    t,
                    normal,
                    ao: self.ambient_occlusion(p, normal),
                }
            }
            None => Trace {
                hit: false,
                t: -1.0,
                normal: Vec3::Y,
                ao: if ground_ao_t >= 0.0 {
                    self.ambient_occlusion(ray.origin + ray.dir * ground_ao_t, Vec3::Y)
                } else {
                    1.0
                },
            },
        }
    }

    fn shade_surface(&self, n: Vec3, ao: f32, view_dir: Vec3) -> Vec3 {
        let u = self.u;
        let key_dir = Vec3::from_slice(&u.key_light[..3]);
        let fill_dir = Vec3::from_slice(&u.fill_light[..3]);
        let key = wrap_diffuse(n, key_dir, 0.1) * u.key_light[3];
        let fill = wrap_diffuse(n, fill_dir, 0.5) * u.fill_light[3];
        let hemi = mix3(GROUND_AMBIENT, SKY_AMBIENT, 0.5 + 0.5 * n.y);
        let half_dir = (key_dir - view_dir).normalize();
        let spec = SPECULAR * n.dot(half_dir).max(0.0).powf(SHININESS) * u.key_light[3];
        let diffuse = KEY_COLOR * key * (0.5 + 0.5 * ao) + (FILL_COLOR * fill + hemi) * ao;
        ALBEDO * diffuse + Vec3::splat(spec * ao)
    }

    fn ground_from_below(&self, ray: Ray) -> bool {
        ray.origin.y < self.u.volume[3]
    }

    fn ground_t(&self, ray: Ray) -> f32 {
        if self.u.flags[1] != 1 || ray.dir.y.abs() <= 1e-6 {
            return -1.0;
        }
        let t = (self.u.volume[3] - ray.origin.y) / ray.dir.y;
        if t > 0.0 { t } else { -1.0 }
    }

    fn shade_ground(&self, ray: Ray, t: f32, ao: f32, behind: Vec3) -> Vec3 {
        let u = self.u;
        let p = ray.origin + ray.dir * t;
        let width = (t * u.eye[3] / ray.dir.y.abs().max(0.25)).max(1e-6);
        let minor_fade = 1.0 - smoothstep(0.1 * MINOR_SPACING, 0.3 * MINOR_SPACING, width);
        let minor = grid_line(p.x, MINOR_SPACING, width).max(grid_line(p.z, MINOR_SPACING, width))
            * minor_fade;
        let major = grid_line(p.x, MAJOR_SPACING, width).max(grid_line(p.z, MAJOR_SPACING, width));
        let mut color = mix3(FLOOR_COLOR, MINOR_LINE_COLOR, minor);
        color = mix3(color, MAJOR_LINE_COLOR, major);
        color = mix3(color, X_AXIS_COLOR, grid_line(p.z, 1000.0, 1.5 * width));
        color = mix3(color, Z_AXIS_COLOR, grid_line(p.x, 1000.0, 1.5 * width));
        color *= 1.0 - CONTACT_SHADOW + CONTACT_SHADOW * ao;
        let fade = 1.0 - smoothstep(GRID_FADE_START, GRID_FADE_END, Vec2::new(p.x, p.z).length());
        let mut alpha = fade;
        if self.ground_from_below(ray) {
            alpha = fade * 0.5 * minor.max(major);
        }
        mix3(behind, color, alpha)
    }

    fn shade_ray(&self, ray: Ray) -> Shaded {
        let t_ground = self.ground_t(ray);
        let mut ground_ao_t = -1.0;
        if t_ground > 0.0 && self.u.flags[2] == 1 && !self.ground_from_below(ray) {
            let g = ray.origin + ray.dir * t_ground;
            let inside = |i: usize, v: f32| self.u.clip_min[i] <= v && v <= self.u.clip_max[i];
            if inside(0, g.x) && inside(2, g.z) && self.occlusion_possible(g) {
                ground_ao_t = t_ground;
            }
        }
        let trace = self.trace_ray(ray, ground_ao_t);
        let mut color = background(ray.dir);
        if trace.hit {
            color = self.shade_surface(trace.normal, trace.ao, ray.dir);
        }
        if t_ground > 0.0 && (!trace.hit || t_ground < trace.t) {
            let ao = if trace.hit { 1.0 } else { trace.ao };
            color = self.shade_ground(ray, t_ground, ao, color);
        }
        Shaded {
            color,
            hit: trace.hit,
        }
    }
}

struct Trace {
    hit: bool,
    t: f32,
    normal: Vec3,
    ao: f32,
}

fn background(dir: Vec3) -> Vec3 {
    mix3(BACKGROUND_HORIZON, BACKGROUND_TOP, dir.y.clamp(0.0, 1.0))
}

fn wrap_diffuse(n: Vec3, l: Vec3, wrap: f32) -> f32 {
    ((n.dot(l) + wrap) / (1.0 + wrap)).max(0.0)
}

fn grid_line(coord: f32, spacing: f32, width: f32) -> f32 {
    let u = coord / spacing + 0.5;
    let dist = (u - u.floor() - 0.5).abs() * spacing;
    (1.0 - dist / width).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::viewport::camera::OrbitCamera;
    use crate::viewport::uniforms::ViewSettings;
    use std::sync::Arc;

    #[test]
    fn the_srgb_fit_stays_within_half_a_step_of_the_exact_curve() {
        let exact = |x: f32| {
            if x <= 0.0031308 {
                12.92 * x
            } else {
                1.055 * x.powf(1.0 / 2.4) - 0.055
            }
        };
        let worst = (0..=100_000)
            .map(|i| i as f32 / 100_000.0)
            .map(|x| (srgb_encode(Vec3::splat(x)).x - exact(x)).abs())
            .fold(0.0f32, f32::max);
        assert!(worst * 255.0 < 0.45, "worst error {} / 255", worst * 255.0);
        assert_eq!(
            srgb_encode(Vec3::new(-1.0, 0.0, 2.0)),
            Vec3::new(0.0, 0.0, 1.0)
        );
    }

    #[test]
    fn sampling_matches_the_engine() {
        let v = Volume::from_fn(9, |i, j, k| (i * 81 + j * 9 + k) as f32 * 0.01 - 2.0);
        for p in [
            Vec3::new(0.1, -0.33, 0.72),
            Vec3::splat(-1.0),
            Vec3::new(0.99, 0.0, -0.5),
        ] {
            assert!((sdf_sample(&v, p) - v.sample(p)).abs() < 1e-5);
        }
    }

    #[test]
    fn a_sphere_is_hit_where_expected() {
        let n = 48;
        let proto = Volume::filled(n, 0.0);
        let volume = Volume::from_fn(n, |i, j, k| {
            (proto.cell_center(i, j, k).length() - 0.5).clamp(-0.1, 0.1)
        });
        let scene = SdfScene::new(Arc::new(volume), 0.1);
        let camera = OrbitCamera::default();
        let u = ViewUniforms::new(
            &camera,
            64.0,
            64.0,
            Some(&scene),
            &ViewSettings::default(),
            true,
        );
        let eye = camera.eye();
        let t = trace(&scene, &u, eye, -eye.normalize()).expect("hits the sphere");
        assert!((t - (eye.length() - 0.5)).abs() < 0.01, "t = {t}");
        let image = render(Some(&scene), &u, 64, 64);
        let hits = image.hit.iter().filter(|&&h| h).count();
        // The sphere's disc covers about pi r'^2 of the image, r' its projected radius.
        let r = 0.5 / (eye.length() * (0.5 * camera.fov_y).tan()) * 32.0;
        let expected = std::f32::consts::PI * r * r;
        assert!(
            (hits as f32 - expected).abs() < 0.1 * expected,
            "{hits} vs {expected}"
        );
    }
}
