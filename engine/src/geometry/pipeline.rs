//! The conversion pipeline shared by the CLI, the editor and the tests: a loaded shape ->
//! canonical frame -> TSDF -> surface mesh back in the input's frame.

use super::frame::CanonicalFrame;
use super::import::LoadedShape;
use super::marching_cubes;
use super::mesh::TriMesh;
use super::tsdf::{self, ProgressFn, TsdfParams};
use super::volume::Volume;
use crate::{Error, Result};

/// A TSDF together with the frame it lives in.
#[derive(Clone, Debug)]
pub struct FramedTsdf {
    /// The TSDF over [-1, 1]^3 in canonical coordinates.
    pub volume: Volume,
    /// Maps the input's coordinates to the canonical ones.
    pub frame: CanonicalFrame,
}

/// The canonical frame of a loaded shape.
pub fn shape_frame(shape: &LoadedShape) -> Result<CanonicalFrame> {
    let frame = match shape {
        LoadedShape::Mesh(mesh) => match mesh.bounds() {
            Some((lo, hi)) => CanonicalFrame::fit(lo, hi),
            None => Err("the mesh has no vertices".into()),
        },
        LoadedShape::Voxels(grid) => tsdf::voxel_frame(grid)
            .ok_or_else(|| "the voxel grid has no occupied voxel".to_string()),
    };
    frame.map_err(Error::Invalid)
}

/// The TSDF of a loaded shape in its own canonical frame.
pub fn shape_tsdf(
    shape: &LoadedShape,
    params: &TsdfParams,
    progress: ProgressFn<'_>,
) -> Result<FramedTsdf> {
    let frame = shape_frame(shape)?;
    shape_tsdf_in_frame(shape, &frame, params, progress)
}

/// The TSDF of a loaded shape in a given canonical frame (e.g. another shape's).
pub fn shape_tsdf_in_frame(
    shape: &LoadedShape,
    frame: &CanonicalFrame,
    params: &TsdfParams,
    progress: ProgressFn<'_>,
) -> Result<FramedTsdf> {
    let volume = match shape {
        LoadedShape::Mesh(mesh) => {
            let mut canonical = mesh.clone();
            canonical.normals.clear();
            canonical.transform_points(|p| frame.canonical_from_input(p));
            tsdf::tsdf_from_mesh_with_progress(&canonical, params, progress)?
        }
        LoadedShape::Voxels(grid) => tsdf::tsdf_from_voxels(grid, frame, params)?,
    };
    Ok(FramedTsdf {
        volume,
        frame: *frame,
    })
}

/// The zero level set of a TSDF as a mesh in canonical coordinates.
pub fn surface(volume: &Volume) -> TriMesh {
    marching_cubes::extract(volume, 0.0)
}

/// The zero level set of a framed TSDF as a mesh in the input's coordinates.
pub fn surface_in_input_frame(tsdf: &FramedTsdf) -> TriMesh {
    tsdf.frame.mesh_to_input(&surface(&tsdf.volume))
}
