//! The viewport's orbit camera (Blender-like navigation) and primary-ray generation.
//!
//! Rays come from the inverse view-projection alone ([`ray_from_ndc`]), the same arithmetic
//! as `primary_ray` in `shaders/lib/camera.wgsl`, so a picked ray is the ray the shader traced
//! through that pixel.

use glam::camera::rh::{proj::directx, view};
use glam::{Mat4, Vec2, Vec3, Vec4};

/// Near clip plane distance, world units.
pub const NEAR: f32 = 0.01;
/// Far clip plane distance, world units.
pub const FAR: f32 = 100.0;
/// Closest and farthest allowed distance from the camera to its target.
pub const DISTANCE_RANGE: (f32, f32) = (0.05, 40.0);
/// Orbit speed, radians per point of drag.
pub const ORBIT_RADIANS_PER_POINT: f32 = 0.008;
/// Pitch limit (just short of straight up or down, where the view would flip).
pub const MAX_PITCH: f32 = 1.55;

/// A perspective camera orbiting a target point, Y up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    /// The point the camera looks at and orbits about, world units.
    pub target: Vec3,
    /// Rotation about +Y, radians; 0 puts the camera on +Z looking towards -Z.
    pub yaw: f32,
    /// Elevation above the XZ plane, radians, within [-MAX_PITCH, MAX_PITCH].
    pub pitch: f32,
    /// Distance from the camera to the target, world units.
    pub distance: f32,
    /// Vertical field of view, radians.
    pub fov_y: f32,
}

impl Default for OrbitCamera {
    /// Looks at the origin from the front-right, a little above (the bench's front faces -Z).
    fn default() -> Self {
        Self {
            target: Vec3::ZERO,
            yaw: std::f32::consts::PI - 0.65,
            pitch: 0.42,
            distance: 3.2,
            fov_y: 40f32.to_radians(),
        }
    }
}

impl OrbitCamera {
    /// Unit vector from the target towards the camera.
    pub fn backward(&self) -> Vec3 {
        let (sy, cy) = self.yaw.sin_cos();
        let (sp, cp) = self.pitch.sin_cos();
        Vec3::new(cp * sy, sp, cp * cy)
    }

    /// Camera position, world units.
    pub fn eye(&self) -> Vec3 {
        self.target + self.distance * self.backward()
    }

    /// The camera's right, up and forward unit vectors in world space.
    pub fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let forward = -self.backward();
        let right = forward.cross(Vec3::Y).normalize_or(Vec3::X);
        let up = right.cross(forward);
        (right, up, forward)
    }

    /// World to view transform (right-handed, camera looking down -Z).
    pub fn view_from_world(&self) -> Mat4 {
        view::look_at_mat4(self.eye(), self.target, Vec3::Y)
    }

    /// View to clip transform for a viewport of `aspect` = width / height: WebGPU's
    /// convention, depth in [0, 1], NDC y up.
    pub fn clip_from_view(&self, aspect: f32) -> Mat4 {
        directx::perspective(self.fov_y, aspect.max(1e-3), NEAR, FAR)
    }

    /// The view-projection.
    pub fn clip_from_world(&self, aspect: f32) -> Mat4 {
        self.clip_from_view(aspect) * self.view_from_world()
    }

    /// The inverse view-projection: what the shader gets to build its rays.
    pub fn world_from_clip(&self, aspect: f32) -> Mat4 {
        self.clip_from_world(aspect).inverse()
    }

    /// World size of one pixel at unit distance from the camera, for a viewport
    /// `height_px` pixels high.
    pub fn pixel_spread(&self, height_px: f32) -> f32 {
        2.0 * (0.5 * self.fov_y).tan() / height_px.max(1.0)
    }

    /// The primary ray `(origin, unit direction)` through `pixel` of a viewport of `size`
    /// (both in the same units, origin at the top-left corner, y down); pixel centres sit at
    /// half-integers.
    pub fn ray(&self, pixel: Vec2, size: Vec2) -> (Vec3, Vec3) {
        let aspect = size.x / size.y.max(1e-6);
        ray_from_ndc(self.world_from_clip(aspect), ndc_from_pixel(pixel, size))
    }

    /// Orbits by a drag of `delta` points: right turns the view about +Y, down raises the
    /// camera.
    pub fn orbit(&mut self, delta: Vec2) {
        self.yaw = (self.yaw - delta.x * ORBIT_RADIANS_PER_POINT).rem_euclid(std::f32::consts::TAU);
        self.pitch = (self.pitch + delta.y * ORBIT_RADIANS_PER_POINT).clamp(-MAX_PITCH, MAX_PITCH);
    }

    /// Pans by a drag of `delta` points in a viewport `height` points high: the point under
    /// the cursor at the target's depth follows the cursor.
    pub fn pan(&mut self, delta: Vec2, height: f32) {
        let (right, up, _) = self.basis();
        let world_per_point = self.distance * self.pixel_spread(height);
        self.target += (-delta.x * right + delta.y * up) * world_per_point;
    }

    /// Scales the distance by `factor` (< 1 zooms in) about the point under `pixel` at the
    /// target's depth, which stays put on screen.
    pub fn zoom_towards(&mut self, factor: f32, pixel: Vec2, size: Vec2) {
        let new_distance = (self.distance * factor).clamp(DISTANCE_RANGE.0, DISTANCE_RANGE.1);
        let factor = new_distance / self.distance;
        let (origin, dir) = self.ray(pixel, size);
        let forward = -self.backward();
        let along = dir.dot(forward);
        if along > 1e-4 {
            // Where the cursor ray crosses the plane through the target facing the camera.
            let t = (self.target - origin).dot(forward) / along;
            let anchor = origin + t * dir;
            self.target = anchor + (self.target - anchor) * factor;
        }
        self.distance = new_distance;
    }

    /// Aims at the box `[min, max]` and backs off until its bounding sphere fits a viewport
    /// of `aspect`, keeping the viewing direction.
    pub fn frame(&mut self, min: Vec3, max: Vec3, aspect: f32) {
        let radius = (0.5 * (max - min).length()).max(1e-3);
        let half_fov_y = 0.5 * self.fov_y;
        let half_fov_x = (half_fov_y.tan() * aspect.max(1e-3)).atan();
        let half_fov = half_fov_y.min(half_fov_x);
        self.target = 0.5 * (min + max);
        self.distance = (1.05 * radius / half_fov.sin()).clamp(DISTANCE_RANGE.0, DISTANCE_RANGE.1);
    }
}

/// Normalised device coordinates of `pixel` in a viewport of `size` (y down in pixels, up in
/// NDC): the values the full-screen triangle interpolates at that pixel.
pub fn ndc_from_pixel(pixel: Vec2, size: Vec2) -> Vec2 {
    Vec2::new(
        2.0 * pixel.x / size.x.max(1e-6) - 1.0,
        1.0 - 2.0 * pixel.y / size.y.max(1e-6),
    )
}

/// The world point at `ndc` and clip depth `depth` (0 near, 1 far).
pub fn unproject(world_from_clip: Mat4, ndc: Vec2, depth: f32) -> Vec3 {
    let h = world_from_clip * Vec4::new(ndc.x, ndc.y, depth, 1.0);
    h.truncate() / h.w
}

/// The primary ray `(origin on the near plane, unit direction)` through `ndc`, as the
/// shader's `primary_ray`.
pub fn ray_from_ndc(world_from_clip: Mat4, ndc: Vec2) -> (Vec3, Vec3) {
    let near = unproject(world_from_clip, ndc, 0.0);
    let far = unproject(world_from_clip, ndc, 1.0);
    (near, (far - near).normalize_or(Vec3::NEG_Z))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).length() < tol
    }

    #[test]
    fn centre_ray_points_at_the_target() {
        let cam = OrbitCamera::default();
        let size = Vec2::new(640.0, 480.0);
        let (origin, dir) = cam.ray(size * 0.5, size);
        assert!(
            close(origin, cam.eye() + NEAR * dir, 1e-3),
            "{origin} vs {}",
            cam.eye()
        );
        assert!(close(dir, (cam.target - cam.eye()).normalize(), 1e-4));
    }

    #[test]
    fn rays_reproject_to_their_pixels() {
        let cam = OrbitCamera {
            target: Vec3::new(0.1, -0.2, 0.3),
            ..OrbitCamera::default()
        };
        let size = Vec2::new(300.0, 200.0);
        let clip_from_world = cam.clip_from_world(1.5);
        for pixel in [
            Vec2::new(0.5, 0.5),
            Vec2::new(299.5, 10.0),
            Vec2::new(120.0, 180.0),
        ] {
            let (origin, dir) = cam.ray(pixel, size);
            let clip = clip_from_world * (origin + 2.0 * dir).extend(1.0);
            let ndc = clip.truncate().truncate() / clip.w;
            let back = Vec2::new((ndc.x + 1.0) * 0.5 * size.x, (1.0 - ndc.y) * 0.5 * size.y);
            assert!((back - pixel).length() < 1e-2, "{pixel} -> {back}");
        }
    }

    #[test]
    fn screen_axes_follow_the_view() {
        let cam = OrbitCamera::default();
        let size = Vec2::new(400.0, 400.0);
        let (_, centre) = cam.ray(Vec2::new(200.0, 200.0), size);
        let (_, right) = cam.ray(Vec2::new(300.0, 200.0), size);
        let (_, top) = cam.ray(Vec2::new(200.0, 100.0), size);
        let (r, u, _) = cam.basis();
        assert!((right - centre).dot(r) > 0.0);
        assert!((top - centre).dot(u) > 0.0);
    }

    #[test]
    fn zoom_keeps_the_point_under_the_cursor() {
        let mut cam = OrbitCamera::default();
        let size = Vec2::new(800.0, 600.0);
        let pixel = Vec2::new(600.0, 150.0);
        let anchor_of = |cam: &OrbitCamera| {
            let (o, d) = cam.ray(pixel, size);
            let f = -cam.backward();
            o + d * ((cam.target - o).dot(f) / d.dot(f))
        };
        let before = anchor_of(&cam);
        cam.zoom_towards(0.5, pixel, size);
        let after = anchor_of(&cam);
        assert!(close(before, after, 1e-3), "{before} vs {after}");
        assert!((cam.distance - 1.6).abs() < 1e-4);
    }

    #[test]
    fn pan_moves_the_target_with_the_cursor() {
        let mut cam = OrbitCamera::default();
        let height = 500.0;
        let before = cam.target;
        cam.pan(Vec2::new(50.0, 0.0), height);
        let (right, _, _) = cam.basis();
        let moved = (cam.target - before).dot(right);
        let expected = -50.0 * cam.distance * cam.pixel_spread(height);
        assert!((moved - expected).abs() < 1e-5);
    }

    #[test]
    fn frame_fits_the_bounding_sphere() {
        let mut cam = OrbitCamera::default();
        cam.frame(Vec3::new(-0.9, -0.5, -0.3), Vec3::new(0.9, 0.5, 0.3), 1.6);
        assert!(close(cam.target, Vec3::ZERO, 1e-6));
        let radius = Vec3::new(0.9, 0.5, 0.3).length();
        assert!(cam.distance * (0.5 * cam.fov_y).sin() >= radius);
    }

    #[test]
    fn orbit_clamps_pitch() {
        let mut cam = OrbitCamera::default();
        cam.orbit(Vec2::new(0.0, 1e4));
        assert_eq!(cam.pitch, MAX_PITCH);
        cam.orbit(Vec2::new(0.0, -1e5));
        assert_eq!(cam.pitch, -MAX_PITCH);
    }
}
