//! Geometry: triangle meshes, file import/export, the canonical frame, TSDF volumes and
//! surface extraction.

pub mod atomic;
pub mod binvox;
pub mod bvh;
pub mod components;
pub mod edt;
pub mod export;
pub mod frame;
pub mod import;
pub mod marching_cubes;
pub mod mesh;
pub mod parts;
pub mod pipeline;
pub mod primitives;
pub mod tsdf;
pub mod volume;
pub mod voxelize;

pub use frame::CanonicalFrame;
pub use mesh::TriMesh;
pub use volume::Volume;
