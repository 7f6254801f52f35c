//! The wgpu SDF viewport: the current TSDF raymarched on the GPU (`shaders/raymarch.wgsl`).
//!
//! | module | job |
//! | --- | --- |
//! | [`camera`] | orbit camera (orbit / pan / zoom to cursor / frame) and primary rays for picking |
//! | [`scene`] | the volume plus what is derived on upload: brick map, bounds, ground height |
//! | [`uniforms`] | the `#[repr(C)]` uniform block and the settings it is built from |
//! | [`shader_source`] | embedded WGSL and the `#include` expansion of `shaders/lib/` pieces |
//! | [`renderer`] | pipeline, textures, the egui paint callback, an offscreen target |
//! | [`cpu_reference`] | the shader ported to Rust, the reference for the render tests |
//! | [`adapter`] | adapter choice with a CPU fallback, headless devices |
//! | [`overlay`] | the painted-region mask upload and the tool markers drawn over the image |
//! | [`preview`] | the streamed preview meshes as vertex data for the mesh mode |
//! | [`widget`] | the egui widget: navigation input, paint callback, axis gizmo |

pub mod adapter;
pub mod camera;
pub mod cpu_reference;
pub mod gpu_resources;
pub mod offscreen;
pub mod overlay;
pub mod preview;
pub mod renderer;
pub mod scene;
pub mod shader_source;
pub mod uniforms;
pub mod widget;

pub use camera::OrbitCamera;
pub use offscreen::OffscreenTarget;
pub use overlay::{Marker, RegionOverlay};
pub use preview::PreviewMesh;
pub use renderer::{SdfRenderer, ViewportCallback};
pub use scene::SdfScene;
pub use uniforms::{ViewSettings, ViewUniforms};
pub use widget::Viewport;
