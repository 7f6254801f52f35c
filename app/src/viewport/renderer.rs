//! The GPU side of the viewport: the raymarch pipeline, the volume and brick textures, the
//! egui paint callback ([`ViewportCallback`], after egui's `custom3d_wgpu` demo), the
//! reduced-resolution path with its upscaling blit; the pipelines, textures and bind groups
//! it is built from are in [`super::gpu_resources`], the offscreen target for tests and
//! benchmarks in [`super::offscreen`].
//!
//! The [`SdfRenderer`] is built once from eframe's wgpu render state and kept in egui-wgpu's
//! `callback_resources`; every frame the callback's `prepare` writes the uniforms (and
//! uploads the volume when the scene's generation changed) and `paint` draws one triangle.
//! When the frame asks for a render size (below the viewport's, as on CPU rasterisers while
//! the camera moves), `prepare` raymarches into a texture of that size and `paint` stretches
//! it over the viewport.

use std::sync::Arc;

use anyhow::{Result, anyhow};
use eframe::egui_wgpu::{self, wgpu};

use super::gpu_resources::{
    begin_pass, create_bind_group, create_depth, create_volume_texture, f16_bits, mesh_pipeline,
    sampler_entry, screen_pipeline, texture_entry, write_volume,
};
use super::overlay::RegionOverlay;
use super::preview::PreviewMesh;
use super::scene::SdfScene;
use super::shader_source;
use super::uniforms::ViewUniforms;

/// How the shader reads the TSDF.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VolumeSampling {
    /// One hardware trilinear sample per lookup: R32Float when the device has
    /// `FLOAT32_FILTERABLE`, else R16Float. Fastest.
    Hardware,
    /// Eight `textureLoad`s and trilinear interpolation in the shader on R32Float: the exact
    /// arithmetic of the CPU reference.
    Exact,
}

/// The texture format of the TSDF for `sampling` on a device with `features`.
pub fn volume_format(sampling: VolumeSampling, features: wgpu::Features) -> wgpu::TextureFormat {
    match sampling {
        VolumeSampling::Exact => wgpu::TextureFormat::R32Float,
        VolumeSampling::Hardware if features.contains(wgpu::Features::FLOAT32_FILTERABLE) => {
            wgpu::TextureFormat::R32Float
        }
        VolumeSampling::Hardware => wgpu::TextureFormat::R16Float,
    }
}

/// A preview mesh on the GPU.
struct PreviewBuffers {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    generation: u64,
}

/// A reduced-resolution render target and its blit bind group.
struct ScaledTarget {
    size: [u32; 2],
    view: wgpu::TextureView,
    blit_bind_group: wgpu::BindGroup,
    /// Depth for the mesh mode, made on first use.
    depth: Option<wgpu::TextureView>,
}

/// The raymarch pipelines, the textures they read and the upscaling blit.
///
/// A frame is two draws: `background` (full-screen triangle, no trace) and `trace` (the
/// back faces of the clip box, so each pixel whose ray can meet the shape is shaded once
/// more, with the trace). On SIMD rasterisers such as llvmpipe, where a loop costs at least
/// one full iteration per pixel, this keeps the background nearly free. One renderer serves
/// one viewport (the uniforms and the reduced-resolution target are per renderer).
pub struct SdfRenderer {
    background: wgpu::RenderPipeline,
    trace: wgpu::RenderPipeline,
    /// Whether the last uniforms asked for the trace draw (a volume and a non-empty box).
    draw_trace: bool,
    bind_group_layout: wgpu::BindGroupLayout,
    uniform_buffer: wgpu::Buffer,
    bind_group: wgpu::BindGroup,
    volume_sampler: wgpu::Sampler,
    volume_texture: wgpu::Texture,
    brick_texture: wgpu::Texture,
    /// The painted-region mask (R8Unorm), a 1^3 placeholder without one.
    mask_texture: wgpu::Texture,
    uploaded_region: Option<u64>,
    sampling: VolumeSampling,
    volume_format: wgpu::TextureFormat,
    uploaded_generation: Option<u64>,
    target_format: wgpu::TextureFormat,
    blit: wgpu::RenderPipeline,
    blit_layout: wgpu::BindGroupLayout,
    blit_sampler: wgpu::Sampler,
    scaled: Option<ScaledTarget>,
    paint_scaled: bool,
    /// The mesh mode's pipeline (shares the raymarch bind group).
    mesh: wgpu::RenderPipeline,
    preview: Option<PreviewBuffers>,
    show_preview: bool,
}

impl SdfRenderer {
    /// The renderer for `target_format` with hardware-filtered volume sampling.
    pub fn new(device: &wgpu::Device, target_format: wgpu::TextureFormat) -> Result<Self> {
        Self::with_sampling(device, target_format, VolumeSampling::Hardware)
    }

    /// Compiles the shaders and builds the pipelines for `target_format`.
    pub fn with_sampling(
        device: &wgpu::Device,
        target_format: wgpu::TextureFormat,
        sampling: VolumeSampling,
    ) -> Result<Self> {
        let volume_format = volume_format(sampling, device.features());
        let filterable = sampling == VolumeSampling::Hardware;
        let raymarch_source = shader_source::raymarch_wgsl()?;
        let blit_source = shader_source::blit_wgsl()?;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let raymarch_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("cns-edit raymarch"),
            source: wgpu::ShaderSource::Wgsl(raymarch_source.into()),
        });
        let mesh_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("cns-edit mesh"),
            source: wgpu::ShaderSource::Wgsl(shader_source::mesh_wgsl()?.into()),
        });
        let blit_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("cns-edit blit"),
            source: wgpu::ShaderSource::Wgsl(blit_source.into()),
        });
        let bind_group_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("cns-edit raymarch bind group layout"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: wgpu::BufferSize::new(
                            std::mem::size_of::<ViewUniforms>() as u64,
                        ),
                    },
                    count: None,
                },
                texture_entry(1, wgpu::TextureViewDimension::D3, filterable),
                texture_entry(2, wgpu::TextureViewDimension::D3, false),
                sampler_entry(3, filterable),
                texture_entry(4, wgpu::TextureViewDimension::D3, false),
            ],
        });
        let manual = if sampling == VolumeSampling::Exact {
            1.0
        } else {
            0.0
        };
        let background = screen_pipeline(
            device,
            "cns-edit background pipeline",
            &bind_group_layout,
            &raymarch_module,
            ("vs_fullscreen", None),
            target_format,
            &[("MANUAL_TRILINEAR", manual), ("TRACE", 0.0)],
        );
        // Outward faces wind counter-clockwise, so culling front faces keeps the back ones:
        // every ray that meets the box crosses exactly one, from outside or inside.
        let trace = screen_pipeline(
            device,
            "cns-edit trace pipeline",
            &bind_group_layout,
            &raymarch_module,
            ("vs_clip_box", Some(wgpu::Face::Front)),
            target_format,
            &[("MANUAL_TRILINEAR", manual), ("TRACE", 1.0)],
        );
        let blit_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("cns-edit blit bind group layout"),
            entries: &[
                texture_entry(0, wgpu::TextureViewDimension::D2, true),
                sampler_entry(1, true),
            ],
        });
        let blit = screen_pipeline(
            device,
            "cns-edit blit pipeline",
            &blit_layout,
            &blit_module,
            ("vs_main", None),
            target_format,
            &[],
        );
        let mesh = mesh_pipeline(device, &bind_group_layout, &mesh_module, target_format);
        if let Some(error) = pollster::block_on(scope.pop()) {
            return Err(anyhow!("the viewport pipelines did not build: {error:?}"));
        }
        let uniform_buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("cns-edit view uniforms"),
            size: std::mem::size_of::<ViewUniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let filter = if filterable {
            wgpu::FilterMode::Linear
        } else {
            wgpu::FilterMode::Nearest
        };
        let volume_sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("cns-edit tsdf sampler"),
            mag_filter: filter,
            min_filter: filter,
            ..Default::default()
        });
        let blit_sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("cns-edit blit sampler"),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        let volume_texture =
            create_volume_texture(device, "cns-edit tsdf (empty)", 1, volume_format);
        let brick_texture = create_volume_texture(
            device,
            "cns-edit bricks (empty)",
            1,
            wgpu::TextureFormat::R32Float,
        );
        let mask_texture = create_volume_texture(
            device,
            "cns-edit region mask (empty)",
            1,
            wgpu::TextureFormat::R8Unorm,
        );
        let bind_group = create_bind_group(
            device,
            &bind_group_layout,
            &uniform_buffer,
            [&volume_texture, &brick_texture, &mask_texture],
            &volume_sampler,
        );
        Ok(Self {
            background,
            trace,
            draw_trace: false,
            bind_group_layout,
            uniform_buffer,
            bind_group,
            volume_sampler,
            volume_texture,
            brick_texture,
            mask_texture,
            uploaded_region: None,
            sampling,
            volume_format,
            uploaded_generation: None,
            target_format,
            blit,
            blit_layout,
            blit_sampler,
            scaled: None,
            paint_scaled: false,
            mesh,
            preview: None,
            show_preview: false,
        })
    }

    /// Builds the renderer for eframe's render state and stores it in the egui-wgpu
    /// callback resources, where [`ViewportCallback`] finds it.
    pub fn register(render_state: &egui_wgpu::RenderState) -> Result<()> {
        let renderer = Self::new(&render_state.device, render_state.target_format)?;
        tracing::info!(
            sampling = ?renderer.sampling,
            format = ?renderer.volume_format,
            "viewport renderer ready"
        );
        render_state
            .renderer
            .write()
            .callback_resources
            .insert(renderer);
        Ok(())
    }

    /// The colour format the pipelines render to.
    pub fn target_format(&self) -> wgpu::TextureFormat {
        self.target_format
    }

    /// How the TSDF is sampled, and the texture format it is stored in.
    pub fn sampling(&self) -> (VolumeSampling, wgpu::TextureFormat) {
        (self.sampling, self.volume_format)
    }

    /// Whether the shader must encode sRGB itself (the target is not an sRGB format).
    pub fn encodes_srgb(&self) -> bool {
        !self.target_format.is_srgb()
    }

    /// The generation of the scene whose volume is on the GPU, if any.
    pub fn uploaded_generation(&self) -> Option<u64> {
        self.uploaded_generation
    }

    /// Writes the uniforms and uploads `scene`'s volume if it is not the one on the GPU.
    /// With `render_size`, also records into `encoder` the raymarch at that size (the
    /// uniforms must be built for it), which [`Self::paint`] then stretches over its
    /// viewport; without, `paint` raymarches directly.
    pub fn prepare(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        scene: Option<&SdfScene>,
        uniforms: &ViewUniforms,
        render_size: Option<[u32; 2]>,
    ) {
        if let Some(scene) = scene
            && self.uploaded_generation != Some(scene.generation)
        {
            self.upload(device, queue, scene);
        }
        queue.write_buffer(&self.uniform_buffer, 0, bytemuck::bytes_of(uniforms));
        let box_is_empty = (0..3).any(|i| uniforms.clip_min[i] >= uniforms.clip_max[i]);
        self.draw_trace = uniforms.flags[2] == 1 && !box_is_empty;
        self.paint_scaled = false;
        let Some(size) = render_size.map(|[w, h]| [w.max(1), h.max(1)]) else {
            return;
        };
        if self.scaled.as_ref().is_none_or(|s| s.size != size) {
            self.scaled = Some(self.create_scaled_target(device, size));
        }
        let mesh_mode = self.shows_preview();
        if mesh_mode
            && let Some(scaled) = &mut self.scaled
            && scaled.depth.is_none()
        {
            scaled.depth = Some(create_depth(device, size));
        }
        let Some(scaled) = &self.scaled else {
            return;
        };
        {
            let mut pass = begin_pass(encoder, &scaled.view, "cns-edit scaled raymarch");
            if mesh_mode {
                pass.set_bind_group(0, &self.bind_group, &[]);
                pass.set_pipeline(&self.background);
                pass.draw(0..3, 0..1);
            } else {
                self.draw_raymarch(&mut pass);
            }
        }
        if let (true, Some(preview), Some(depth)) = (mesh_mode, &self.preview, &scaled.depth) {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("cns-edit preview mesh"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &scaled.view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Load,
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.mesh);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_vertex_buffer(0, preview.vertices.slice(..));
            pass.set_index_buffer(preview.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..preview.index_count, 0, 0..1);
        }
        self.paint_scaled = true;
    }

    fn create_scaled_target(&self, device: &wgpu::Device, size: [u32; 2]) -> ScaledTarget {
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("cns-edit scaled raymarch target"),
            size: wgpu::Extent3d {
                width: size[0],
                height: size[1],
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: self.target_format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let blit_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("cns-edit blit bind group"),
            layout: &self.blit_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&self.blit_sampler),
                },
            ],
        });
        ScaledTarget {
            size,
            view,
            blit_bind_group,
            depth: None,
        }
    }

    fn upload(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, scene: &SdfScene) {
        let n = scene.volume.n as u32;
        let nb = scene.bricks.bricks_per_axis as u32;
        tracing::debug!(
            n,
            bricks = nb,
            generation = scene.generation,
            "uploading TSDF"
        );
        let volume_texture = create_volume_texture(device, "cns-edit tsdf", n, self.volume_format);
        let brick_texture =
            create_volume_texture(device, "cns-edit bricks", nb, wgpu::TextureFormat::R32Float);
        // The data are x-major (z fastest), which is the texture's x: texel (x, y, z) holds
        // cell (k, j, i) and the shader swizzles its lookups.
        if self.volume_format == wgpu::TextureFormat::R16Float {
            let halves: Vec<u16> = scene.volume.data.iter().map(|&v| f16_bits(v)).collect();
            write_volume(queue, &volume_texture, n, 2, bytemuck::cast_slice(&halves));
        } else {
            write_volume(
                queue,
                &volume_texture,
                n,
                4,
                bytemuck::cast_slice(&scene.volume.data),
            );
        }
        write_volume(
            queue,
            &brick_texture,
            nb,
            4,
            bytemuck::cast_slice(&scene.bricks.skip),
        );
        self.volume_texture = volume_texture;
        self.brick_texture = brick_texture;
        self.rebuild_bind_group(device);
        self.uploaded_generation = Some(scene.generation);
    }

    fn rebuild_bind_group(&mut self, device: &wgpu::Device) {
        self.bind_group = create_bind_group(
            device,
            &self.bind_group_layout,
            &self.uniform_buffer,
            [
                &self.volume_texture,
                &self.brick_texture,
                &self.mask_texture,
            ],
            &self.volume_sampler,
        );
    }

    /// Switches the mesh mode on with `preview` (uploaded if it is not the one on the GPU) or
    /// off with `None`. In mesh mode the next [`Self::prepare`] draws the background and the
    /// mesh, with depth, into a target of its `render_size` (which must then be given).
    pub fn set_preview(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        preview: Option<&PreviewMesh>,
    ) {
        let Some(preview) = preview.filter(|p| !p.is_empty()) else {
            self.show_preview = false;
            return;
        };
        self.show_preview = true;
        if self
            .preview
            .as_ref()
            .is_some_and(|p| p.generation == preview.generation)
        {
            return;
        }
        let buffer = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| {
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (bytes.len() as u64).next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT),
                usage: usage | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&buffer, 0, bytes);
            buffer
        };
        self.preview = Some(PreviewBuffers {
            vertices: buffer(
                "cns-edit preview vertices",
                bytemuck::cast_slice(&preview.vertices),
                wgpu::BufferUsages::VERTEX,
            ),
            indices: buffer(
                "cns-edit preview indices",
                bytemuck::cast_slice(&preview.indices),
                wgpu::BufferUsages::INDEX,
            ),
            index_count: preview.indices.len() as u32,
            generation: preview.generation,
        });
    }

    /// Whether the mesh mode is on.
    pub fn shows_preview(&self) -> bool {
        self.show_preview && self.preview.is_some()
    }

    /// Uploads the painted-region mask if it is not the one on the GPU (`None`: no region;
    /// the uniforms' [`ViewUniforms::with_region_mask`] must agree).
    pub fn set_region(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        region: Option<&RegionOverlay>,
    ) {
        let Some(region) = region else {
            return;
        };
        if self.uploaded_region == Some(region.generation) {
            return;
        }
        let n = region.n as u32;
        let texture = create_volume_texture(
            device,
            "cns-edit region mask",
            n,
            wgpu::TextureFormat::R8Unorm,
        );
        write_volume(queue, &texture, n, 1, &region.texels);
        self.mask_texture = texture;
        self.rebuild_bind_group(device);
        self.uploaded_region = Some(region.generation);
    }

    /// Draws into the pass's current viewport: the raymarch, or the stretched
    /// reduced-resolution image when the last [`Self::prepare`] rendered one.
    pub fn paint(&self, pass: &mut wgpu::RenderPass<'_>) {
        match (&self.scaled, self.paint_scaled) {
            (Some(scaled), true) => {
                pass.set_pipeline(&self.blit);
                pass.set_bind_group(0, &scaled.blit_bind_group, &[]);
                pass.draw(0..3, 0..1);
            }
            _ => self.draw_raymarch(pass),
        }
    }

    fn draw_raymarch(&self, pass: &mut wgpu::RenderPass<'_>) {
        pass.set_bind_group(0, &self.bind_group, &[]);
        pass.set_pipeline(&self.background);
        pass.draw(0..3, 0..1);
        if self.draw_trace {
            pass.set_pipeline(&self.trace);
            pass.draw(0..36, 0..1);
        }
    }
}

/// One frame of the viewport for egui: the uniforms and the scene to show.
pub struct ViewportCallback {
    /// Uniforms for this frame (built for `render_size` when there is one).
    pub uniforms: ViewUniforms,
    /// The shape, or `None` for an empty stage.
    pub scene: Option<Arc<SdfScene>>,
    /// Raymarch at this size and stretch it over the viewport, or `None` to raymarch at
    /// the viewport's own resolution.
    pub render_size: Option<[u32; 2]>,
    /// The painted region to tint, if any.
    pub region: Option<Arc<RegionOverlay>>,
    /// A preview mesh to draw instead of the raymarched TSDF (mesh mode), if any.
    pub preview: Option<Arc<PreviewMesh>>,
    /// The viewport's size in physical pixels (the mesh mode's target size without a
    /// `render_size`).
    pub native_size: [u32; 2],
}

impl egui_wgpu::CallbackTrait for ViewportCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen_descriptor: &egui_wgpu::ScreenDescriptor,
        egui_encoder: &mut wgpu::CommandEncoder,
        callback_resources: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        if let Some(renderer) = callback_resources.get_mut::<SdfRenderer>() {
            renderer.set_region(device, queue, self.region.as_deref());
            renderer.set_preview(device, queue, self.preview.as_deref());
            // Mesh mode always renders into a target (it needs a depth buffer egui's pass
            // lacks); the uniforms were built for the native size when there is no
            // render size.
            let render_size = if renderer.shows_preview() {
                Some(self.render_size.unwrap_or(self.native_size))
            } else {
                self.render_size
            };
            renderer.prepare(
                device,
                queue,
                egui_encoder,
                self.scene.as_deref(),
                &self.uniforms,
                render_size,
            );
        }
        Vec::new()
    }

    fn paint(
        &self,
        _info: eframe::egui::PaintCallbackInfo,
        render_pass: &mut wgpu::RenderPass<'static>,
        callback_resources: &egui_wgpu::CallbackResources,
    ) {
        if let Some(renderer) = callback_resources.get::<SdfRenderer>() {
            renderer.paint(render_pass);
        }
    }
}
