//! Rendering without a window: an RGBA8 target with a read-back buffer that the viewport's
//! renderer draws into (tests, benchmarks and `cns-edit render`'s GPU path), and waiting for
//! the GPU.

use anyhow::{Context as _, Result};
use eframe::egui_wgpu::wgpu;

use super::gpu_resources::begin_pass;
use super::renderer::SdfRenderer;
use super::scene::SdfScene;
use super::uniforms::ViewUniforms;

/// An RGBA8 render target with a read-back buffer, for rendering without a window.
pub struct OffscreenTarget {
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    readback: wgpu::Buffer,
    width: u32,
    height: u32,
    padded_bytes_per_row: u32,
}

impl OffscreenTarget {
    /// Colour format of offscreen targets (not sRGB: the shader encodes, as for egui).
    pub const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

    /// A `width` x `height` target of [`Self::FORMAT`].
    pub fn new(device: &wgpu::Device, width: u32, height: u32) -> Self {
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("cns-edit offscreen target"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: Self::FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        let padded_bytes_per_row = (4 * width).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("cns-edit offscreen readback"),
            size: u64::from(padded_bytes_per_row) * u64::from(height),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        Self {
            texture,
            view,
            readback,
            width,
            height,
            padded_bytes_per_row,
        }
    }

    /// Width and height in pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Renders one frame as the egui callback does (uniforms, upload if needed, the
    /// reduced-resolution pass when `render_size` is given, then the draw into this target)
    /// and submits it; returns without waiting for the GPU.
    pub fn render(
        &self,
        renderer: &mut SdfRenderer,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        scene: Option<&SdfScene>,
        uniforms: &ViewUniforms,
        render_size: Option<[u32; 2]>,
    ) -> wgpu::SubmissionIndex {
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("cns-edit offscreen frame"),
        });
        renderer.prepare(device, queue, &mut encoder, scene, uniforms, render_size);
        {
            let mut pass = begin_pass(&mut encoder, &self.view, "cns-edit offscreen pass");
            renderer.paint(&mut pass);
        }
        queue.submit([encoder.finish()])
    }

    /// Copies the target to memory and waits for it: `width * height * 4` bytes, rows top
    /// to bottom.
    pub fn read_rgba(&self, device: &wgpu::Device, queue: &wgpu::Queue) -> Result<Vec<u8>> {
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("cns-edit offscreen readback"),
        });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_bytes_per_row),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
        queue.submit([encoder.finish()]);
        let (sender, receiver) = std::sync::mpsc::channel();
        self.readback
            .slice(..)
            .map_async(wgpu::MapMode::Read, move |result| {
                // The receiver outlives the poll below; a closed channel only means the
                // caller is gone.
                let _ = sender.send(result);
            });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .context("waiting for the offscreen frame")?;
        receiver
            .recv()
            .context("the read-back callback never ran")?
            .context("mapping the read-back buffer")?;
        let row = 4 * self.width as usize;
        let mut rgba = Vec::with_capacity(row * self.height as usize);
        {
            let mapped = self
                .readback
                .slice(..)
                .get_mapped_range()
                .context("reading the mapped buffer")?;
            for y in 0..self.height as usize {
                let start = y * self.padded_bytes_per_row as usize;
                rgba.extend_from_slice(&mapped[start..start + row]);
            }
        }
        self.readback.unmap();
        Ok(rgba)
    }
}

/// Waits until the GPU finished all submitted work.
pub fn wait_idle(device: &wgpu::Device) -> Result<()> {
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .context("waiting for the GPU")?;
    Ok(())
}
