//! Choosing a wgpu adapter: a hardware GPU when there is one, else a CPU rasteriser
//! (lavapipe / llvmpipe / WARP), so the editor opens on machines without a GPU. Also a
//! headless device for tests and benchmarks.

use std::sync::Arc;

use anyhow::{Context as _, Result};
use eframe::egui_wgpu::{self, wgpu};

/// Preference rank of an adapter kind (lower is better) when hardware is wanted.
fn hardware_rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let device = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu | wgpu::DeviceType::Other => 2,
        wgpu::DeviceType::Cpu => 3,
    };
    (device, backend_rank(info.backend))
}

fn backend_rank(backend: wgpu::Backend) -> u8 {
    match backend {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        wgpu::Backend::Gl => 1,
        wgpu::Backend::BrowserWebGpu => 2,
        wgpu::Backend::Noop => 3,
    }
}

/// One line naming an adapter, for logs and the status bar.
pub fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.backend, info.device_type)
}

/// Picks the best adapter that can present to `surface`: hardware first, a CPU adapter only
/// when nothing else works (logged as a warning).
pub fn select_adapter(
    adapters: &[wgpu::Adapter],
    surface: Option<&wgpu::Surface<'_>>,
) -> Result<wgpu::Adapter, String> {
    let mut usable: Vec<&wgpu::Adapter> = adapters
        .iter()
        .filter(|a| a.get_info().backend != wgpu::Backend::Noop)
        .filter(|a| surface.is_none_or(|s| a.is_surface_supported(s)))
        .collect();
    usable.sort_by_key(|a| hardware_rank(&a.get_info()));
    let Some(best) = usable.first() else {
        let names: Vec<String> = adapters.iter().map(|a| describe(&a.get_info())).collect();
        return Err(format!(
            "no wgpu adapter can draw to this window (found: {}); install a GPU driver or Mesa's \
             lavapipe (mesa-vulkan-drivers)",
            if names.is_empty() {
                "none".to_owned()
            } else {
                names.join(", ")
            }
        ));
    };
    let info = best.get_info();
    if info.device_type == wgpu::DeviceType::Cpu {
        tracing::warn!(
            "no hardware GPU adapter; falling back to {}",
            describe(&info)
        );
    } else {
        tracing::info!("wgpu adapter: {}", describe(&info));
    }
    Ok((*best).clone())
}

/// Optional device features the viewport uses when the adapter has them.
pub const OPTIONAL_FEATURES: wgpu::Features = wgpu::Features::FLOAT32_FILTERABLE;

/// eframe's wgpu configuration for the editor: the default one with [`select_adapter`],
/// asking for [`OPTIONAL_FEATURES`] where available.
pub fn wgpu_configuration() -> egui_wgpu::WgpuConfiguration {
    let mut setup = egui_wgpu::WgpuSetupCreateNew::without_display_handle();
    setup.native_adapter_selector = Some(Arc::new(select_adapter));
    let base = Arc::clone(&setup.device_descriptor);
    setup.device_descriptor = Arc::new(move |adapter| {
        let mut descriptor = base(adapter);
        descriptor.required_features |= adapter.features() & OPTIONAL_FEATURES;
        descriptor
    });
    egui_wgpu::WgpuConfiguration {
        wgpu_setup: egui_wgpu::WgpuSetup::CreateNew(setup),
        ..Default::default()
    }
}

/// The status-bar notice for `info`, when the viewport runs on a CPU rasteriser.
pub fn adapter_notice(info: &wgpu::AdapterInfo) -> Option<String> {
    (info.device_type == wgpu::DeviceType::Cpu).then(|| {
        format!(
            "No GPU found: rendering on the CPU with {}, the viewport will be slow.",
            info.name
        )
    })
}

/// A device without a window.
pub struct HeadlessGpu {
    /// The adapter in use.
    pub adapter: wgpu::Adapter,
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
}

/// A headless device on the CPU adapter if there is one (`prefer_cpu`, reproducible across
/// machines, as in CI), else on the best hardware adapter; `Ok(None)` when there is no
/// adapter at all.
pub fn headless_gpu(prefer_cpu: bool) -> Result<Option<HeadlessGpu>> {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    adapters.retain(|a| a.get_info().backend != wgpu::Backend::Noop);
    adapters.sort_by_key(|a| {
        let info = a.get_info();
        let cpu_first = u8::from(!(prefer_cpu && info.device_type == wgpu::DeviceType::Cpu));
        (cpu_first, hardware_rank(&info))
    });
    let Some(adapter) = adapters.into_iter().next() else {
        return Ok(None);
    };
    tracing::info!("headless wgpu adapter: {}", describe(&adapter.get_info()));
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("cns-edit headless device"),
        required_features: adapter.features() & OPTIONAL_FEATURES,
        ..Default::default()
    }))
    .context("creating a wgpu device")?;
    Ok(Some(HeadlessGpu {
        adapter,
        device,
        queue,
    }))
}
