//! The viewport's uniform block ([`ViewUniforms`], the mirror of `ViewUniforms` in
//! `shaders/lib/camera.wgsl`) and the settings it is built from.

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec3};

use super::camera::OrbitCamera;
use super::scene::SdfScene;

/// One directional light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DirectionalLight {
    /// Unit vector from the surface towards the light, world space.
    pub direction: Vec3,
    /// Scale of the light's colour.
    pub intensity: f32,
}

/// Lights of the viewport (their colours are constants of `shaders/lib/shading.wgsl`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// The main light.
    pub key: DirectionalLight,
    /// The softer light from the other side.
    pub fill: DirectionalLight,
    /// Whether the lights turn with the camera (directions are then in view space: x right,
    /// y up, z towards the viewer), like a studio rig on the camera.
    pub follow_camera: bool,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            key: DirectionalLight {
                direction: Vec3::new(-0.55, 0.8, 0.2).normalize(),
                intensity: 1.25,
            },
            fill: DirectionalLight {
                direction: Vec3::new(0.6, -0.05, 0.8).normalize(),
                intensity: 0.3,
            },
            follow_camera: true,
        }
    }
}

/// How the viewport draws, besides the camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewSettings {
    /// The lights.
    pub lighting: Lighting,
    /// Draw the ground grid under the shape.
    pub show_grid: bool,
    /// Smallest sphere-tracing step, in voxels.
    pub min_step_voxels: f32,
    /// Sphere-tracing iterations per ray at most.
    pub max_steps: u32,
    /// Resolution scale while the camera moves (1 = native). Below 1 the raymarch runs at
    /// that fraction of the viewport's pixels per axis and is stretched over it; for CPU
    /// rasterisers. A still camera always renders at native resolution.
    pub moving_render_scale: f32,
}

impl Default for ViewSettings {
    fn default() -> Self {
        Self {
            lighting: Lighting::default(),
            show_grid: true,
            min_step_voxels: 0.25,
            max_steps: 256,
            moving_render_scale: 1.0,
        }
    }
}

/// The uniform block of `shaders/raymarch.wgsl` (see `ViewUniforms` in
/// `shaders/lib/camera.wgsl` for the meaning of each lane).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ViewUniforms {
    /// Inverse view-projection, column-major.
    pub world_from_clip: [[f32; 4]; 4],
    /// The view-projection, column-major.
    pub clip_from_world: [[f32; 4]; 4],
    /// Camera position (xyz) and world size of a pixel at unit distance (w).
    pub eye: [f32; 4],
    /// Direction towards the key light (xyz) and its intensity (w).
    pub key_light: [f32; 4],
    /// Direction towards the fill light (xyz) and its intensity (w).
    pub fill_light: [f32; 4],
    /// Cells per axis, voxel size, truncation, ground height.
    pub volume: [f32; 4],
    /// Brick size (world), bricks per axis, minimum step (world), maximum steps.
    pub march: [f32; 4],
    /// Encode sRGB in the shader, draw the grid, a volume is bound, alpha = hit mask.
    pub flags: [u32; 4],
    /// Lower corner of the box rays are clipped to (the shape's bounds within [-1, 1]^3);
    /// lane 3: cells per axis of the painted-region mask, 0 without one.
    pub clip_min: [f32; 4],
    /// Upper corner of that box.
    pub clip_max: [f32; 4],
}

impl ViewUniforms {
    /// Uniforms for `camera` over a viewport of `width_px` x `height_px` pixels showing
    /// `scene`. `encode_srgb`: the target is not an sRGB format, so the shader encodes.
    pub fn new(
        camera: &OrbitCamera,
        width_px: f32,
        height_px: f32,
        scene: Option<&SdfScene>,
        settings: &ViewSettings,
        encode_srgb: bool,
    ) -> Self {
        let aspect = width_px / height_px.max(1.0);
        let clip_from_world: Mat4 = camera.clip_from_world(aspect);
        let world_from_clip = clip_from_world.inverse();
        let (right, up, forward) = camera.basis();
        let to_world = |d: Vec3| {
            if settings.lighting.follow_camera {
                (d.x * right + d.y * up - d.z * forward).normalize_or(Vec3::Y)
            } else {
                d.normalize_or(Vec3::Y)
            }
        };
        let key = to_world(settings.lighting.key.direction);
        let fill = to_world(settings.lighting.fill.direction);
        let eye = camera.eye();
        let (clip_min, clip_max) = scene.map_or((Vec3::NEG_ONE, Vec3::ONE), SdfScene::clip_box);
        let (volume, march, has_volume) = match scene {
            Some(scene) => {
                let n = scene.volume.n as f32;
                let voxel = scene.volume.voxel_size();
                (
                    [n, voxel, scene.truncation, scene.ground_y],
                    [
                        scene.bricks.brick_size,
                        scene.bricks.bricks_per_axis as f32,
                        settings.min_step_voxels * voxel,
                        settings.max_steps as f32,
                    ],
                    1,
                )
            }
            None => ([1.0, 2.0, 0.1, -1.0], [2.0, 1.0, 0.01, 0.0], 0),
        };
        Self {
            world_from_clip: world_from_clip.to_cols_array_2d(),
            clip_from_world: clip_from_world.to_cols_array_2d(),
            eye: [eye.x, eye.y, eye.z, camera.pixel_spread(height_px)],
            key_light: [key.x, key.y, key.z, settings.lighting.key.intensity],
            fill_light: [fill.x, fill.y, fill.z, settings.lighting.fill.intensity],
            volume,
            march,
            flags: [
                u32::from(encode_srgb),
                u32::from(settings.show_grid),
                has_volume,
                0,
            ],
            clip_min: clip_min.extend(0.0).to_array(),
            clip_max: clip_max.extend(0.0).to_array(),
        }
    }

    /// The same uniforms with alpha carrying the hit mask (1 on the shape, 0 elsewhere), for
    /// tests that compare masks.
    pub fn with_hit_mask_alpha(mut self) -> Self {
        self.flags[3] = 1;
        self
    }

    /// The same uniforms with the painted-region mask of `cells_per_axis`^3 cells bound
    /// (0: no region).
    pub fn with_region_mask(mut self, cells_per_axis: usize) -> Self {
        self.clip_min[3] = cells_per_axis as f32;
        self
    }

    /// The inverse view-projection as a matrix.
    pub fn world_from_clip(&self) -> Mat4 {
        Mat4::from_cols_array_2d(&self.world_from_clip)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_block_layout() {
        // Two 4x4 matrices + eight vec4 lanes; WGSL uniform structs round up to 16 bytes.
        assert_eq!(std::mem::size_of::<ViewUniforms>(), 2 * 64 + 8 * 16);
        assert_eq!(std::mem::size_of::<ViewUniforms>() % 16, 0);
        assert_eq!(std::mem::align_of::<ViewUniforms>(), 4);
        assert_eq!(std::mem::offset_of!(ViewUniforms, eye), 128);
        assert_eq!(std::mem::offset_of!(ViewUniforms, flags), 208);
    }

    #[test]
    fn camera_lights_turn_with_the_view() {
        let camera = OrbitCamera::default();
        let u = ViewUniforms::new(&camera, 200.0, 100.0, None, &ViewSettings::default(), true);
        let key = Vec3::from_slice(&u.key_light[..3]);
        assert!((key.length() - 1.0).abs() < 1e-5);
        // The key light comes from above and from the viewer's side.
        assert!(key.y > 0.3);
        assert!(key.dot(camera.backward()) > 0.0);
        assert_eq!(u.flags, [1, 1, 0, 0]);
    }
}
