//! Smooth space warps: the compact falloff, a drag's displacement field (the handle's
//! neighbourhood moves by `target - handle`, fading out with distance) and its inverse by
//! fixed-point iteration. The eval baselines warp the TSDF and x0 with them.
//!
//! Tried as the drag operator's x_t start (as the other operators start from the operator
//! applied to x_t) and not kept: x_t holds wavelet coefficients, so a fractional warp tore
//! a stretched backrest apart, and a whole-cell warp dropped a raised patch of the thin seat.

use glam::Vec3;

/// Smallest falloff radius of a drag's warp, in world units; it grows to twice the drag's
/// length so that the warp stays invertible.
pub const DRAG_FALLOFF: f32 = 0.3;

/// Fixed-point iterations of a backward warp.
const WARP_ITERATIONS: usize = 12;

/// The compact smooth falloff `(1 - t^2)^3` for `t = r / radius` below 1, else 0.
pub fn falloff(r: f32, radius: f32) -> f32 {
    let t = (r / radius).clamp(0.0, 1.0);
    (1.0 - t * t).powi(3)
}

/// `f^-1(p)` for `f(q) = q + displacement(q)`, by fixed-point iteration (the falloffs keep
/// `f - id` a contraction).
pub fn invert_warp(p: Vec3, displacement: impl Fn(Vec3) -> Vec3) -> Vec3 {
    let mut q = p;
    for _ in 0..WARP_ITERATIONS {
        q = p - displacement(q);
    }
    q
}

/// The falloff radius of a drag from `handle` to `target` whose smallest radius is
/// `min_radius` (all in the same units).
pub fn drag_radius(handle: Vec3, target: Vec3, min_radius: f32) -> f32 {
    min_radius.max(2.0 * target.distance(handle))
}

/// The drag's displacement field: the handle moves to the target, its neighbourhood within
/// [`drag_radius`] along with it.
pub fn drag_displacement(handle: Vec3, target: Vec3, min_radius: f32) -> impl Fn(Vec3) -> Vec3 {
    let d = target - handle;
    let radius = drag_radius(handle, target, min_radius);
    move |q: Vec3| d * falloff(q.distance(handle), radius)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_handle_lands_on_the_target_and_far_points_stay() {
        let (handle, target) = (Vec3::new(0.1, 0.2, 0.0), Vec3::new(0.1, 0.45, 0.1));
        let disp = drag_displacement(handle, target, DRAG_FALLOFF);
        assert!((handle + disp(handle)).distance(target) < 1e-6);
        let far = Vec3::new(0.9, -0.5, 0.3);
        assert_eq!(disp(far), Vec3::ZERO);
        // The inverse maps the target back to the handle, and inverts the warp elsewhere.
        assert!(invert_warp(target, &disp).distance(handle) < 1e-4);
        let q = Vec3::new(0.2, 0.3, -0.05);
        let p = q + disp(q);
        assert!(invert_warp(p, &disp).distance(q) < 1e-4);
        assert_eq!(falloff(0.0, 1.0), 1.0);
        assert_eq!(falloff(2.0, 1.0), 0.0);
    }
}
