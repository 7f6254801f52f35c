//! The two baselines `cns-edit eval` compares the coupled optimisation with (issue 7):
//!
//! - **wavelet**: the paper's ablation, the operator applied directly to the normalised coarse
//!   wavelet volume x0 and decoded by the model's detail decoder
//!   ([`crate::model::ShapeModel::decode`]): delete sets the region's cells to the values of
//!   empty space (x0 of an all-empty TSDF), copy copies the source cells' values to the
//!   shifted cells, resize and rotate resample the moved region (trilinear; cells the region
//!   leaves become empty), cut-paste deletes then copies, drag moves a neighbourhood of the
//!   handle by the displacement with a smooth falloff;
//! - **warp**: classical geometric edits on the TSDF itself, the edit path's exact proposal
//!   ([`crate::ops::geometry::proposal`], where each operator's geometry is defined once).

use glam::Vec3;

use crate::geometry::Volume;
use crate::model::ShapeModel;
use crate::ops::geometry::{region_bounds, source_point};
use crate::ops::warp::{self, DRAG_FALLOFF, invert_warp};
use crate::ops::{Operation, Region};
use crate::{Error, Result};

/// A coarse wavelet volume: `channels` values per cell of an `s^3` grid over [-1, 1]^3,
/// channel-major (`data[((c * s + i) * s + j) * s + k]`, the layout of x0 `[1, C, s, s, s]`).
#[derive(Clone, Debug, PartialEq)]
pub struct CoarseVolume {
    /// Channels (wavelet bands).
    pub channels: usize,
    /// Cells per axis.
    pub size: usize,
    /// The values.
    pub data: Vec<f32>,
}

impl CoarseVolume {
    fn cell_center(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let h = 2.0 / self.size as f32;
        Vec3::new(i as f32 + 0.5, j as f32 + 0.5, k as f32 + 0.5) * h - Vec3::ONE
    }

    fn channel(&self, c: usize) -> Volume {
        let len = self.size.pow(3);
        Volume {
            n: self.size,
            data: self.data[c * len..(c + 1) * len].to_vec(),
        }
    }

    /// Every channel trilinearly sampled at world point `p`.
    fn sample(&self, channels: &[Volume], p: Vec3) -> Vec<f32> {
        channels.iter().map(|v| v.sample(p)).collect()
    }

    /// Replaces each cell by `f(centre)` where that gives `Some(values)`.
    fn remap(&self, f: impl Fn(Vec3) -> Option<Vec<f32>>) -> Self {
        let s = self.size;
        let mut out = self.clone();
        for i in 0..s {
            for j in 0..s {
                for k in 0..s {
                    if let Some(values) = f(self.cell_center(i, j, k)) {
                        for (c, v) in values.into_iter().enumerate() {
                            out.data[((c * s + i) * s + j) * s + k] = v;
                        }
                    }
                }
            }
        }
        out
    }
}

/// The direct wavelet-volume edit of `x0` (see the module docs); `empty` holds the values of
/// empty space, one per channel.
pub fn wavelet_edit_coarse(
    x0: &CoarseVolume,
    empty: &[f32],
    ops: &[Operation],
) -> Result<CoarseVolume> {
    if empty.len() != x0.channels || x0.data.len() != x0.channels * x0.size.pow(3) {
        return Err(Error::Invalid(format!(
            "coarse volume of {} values with {} channels of {}^3 and {} empty values",
            x0.data.len(),
            x0.channels,
            x0.size,
            empty.len()
        )));
    }
    if ops.is_empty() {
        return Err(Error::Invalid("the edit has no operations".into()));
    }
    let mut current = x0.clone();
    for op in ops {
        let src = current.clone();
        let channels: Vec<Volume> = (0..src.channels).map(|c| src.channel(c)).collect();
        let empty_at = |p: Vec3, region: &Region| region.contains(p).then(|| empty.to_vec());
        // Moved region: the cell takes the source's values at `back(p)` when that lies in the
        // region, else empty space where the region was.
        let moved = |region: &Region, back: &dyn Fn(Vec3) -> Vec3, clear: bool| {
            src.remap(|p| {
                let q = back(p);
                if region.contains(q) {
                    Some(src.sample(&channels, q))
                } else if clear {
                    empty_at(p, region)
                } else {
                    None
                }
            })
        };
        // Where each point of the edited shape comes from: the operators' one definition.
        let back = |p: Vec3| source_point(op, p).unwrap_or(p);
        current = match op {
            Operation::Delete { region } => src.remap(|p| empty_at(p, region)),
            Operation::Copy { region, .. } => moved(region, &back, false),
            Operation::CutPaste { region, .. } | Operation::Rotate { region, .. } => {
                moved(region, &back, true)
            }
            Operation::Resize { region, .. } => {
                // The whole box the region spans is scaled (a mask's holes too).
                let (lo, hi) = region_bounds(region)
                    .ok_or_else(|| Error::Invalid("resize: the region is empty".into()))?;
                moved(&Region::Box { min: lo, max: hi }, &back, true)
            }
            Operation::Drag { handle, target } => {
                let disp = warp::drag_displacement(*handle, *target, DRAG_FALLOFF);
                src.remap(|p| Some(src.sample(&channels, invert_warp(p, &disp))))
            }
        };
    }
    Ok(current)
}

/// The wavelet baseline end to end: `tsdf` (at the model's resolution) -> x0 -> edited x0 ->
/// the detail decoder's TSDF, with the model's weights on `device`.
pub fn wavelet_edit(
    model: &ShapeModel,
    tsdf: &Volume,
    ops: &[Operation],
    device: &candle_core::Device,
) -> Result<Volume> {
    let c = |e: candle_core::Error| Error::from_candle("wavelet baseline", e);
    let to_coarse = |volume: &Volume| -> Result<CoarseVolume> {
        let x0 = model.coarse_of(volume, device)?;
        let (_, channels, size, _, _) = x0.dims5().map_err(c)?;
        let data = x0
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(c)?;
        Ok(CoarseVolume {
            channels,
            size,
            data,
        })
    };
    let x0 = to_coarse(tsdf)?;
    let truncation = model.config.representation.truncation;
    let blank = to_coarse(&Volume::filled(tsdf.n, truncation))?;
    // Empty space is constant: every cell of the blank volume holds the same values.
    let empty: Vec<f32> = (0..blank.channels)
        .map(|ch| blank.data[ch * blank.size.pow(3)])
        .collect();
    let edited = wavelet_edit_coarse(&x0, &empty, ops)?;
    let s = edited.size;
    let tensor = candle_core::Tensor::from_vec(edited.data, (1, edited.channels, s, s, s), device)
        .map_err(c)?;
    model.decode(&tensor)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::primitives::cuboid_sdf;
    use crate::measure::edit_quality::occupancy_left;
    use crate::measure::occupied;
    use crate::ops::geometry::proposal;

    fn bar(n: usize, lo: Vec3, hi: Vec3) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            cuboid_sdf(proto.cell_center(i, j, k), lo, hi).clamp(-0.1, 0.1)
        })
    }

    fn two_bars() -> Volume {
        let a = bar(32, Vec3::new(-0.7, -0.1, -0.1), Vec3::new(-0.3, 0.1, 0.1));
        let b = bar(32, Vec3::new(0.3, -0.1, -0.1), Vec3::new(0.7, 0.1, 0.1));
        Volume {
            n: 32,
            data: a.data.iter().zip(&b.data).map(|(x, y)| x.min(*y)).collect(),
        }
    }

    fn left() -> Region {
        Region::Box {
            min: Vec3::new(-0.8, -0.2, -0.2),
            max: Vec3::new(-0.2, 0.2, 0.2),
        }
    }

    #[test]
    fn csg_delete_empties_the_region_and_keeps_the_rest() {
        let input = two_bars();
        let ops = [Operation::Delete { region: left() }];
        let out = proposal(&input, &ops, 0.1).expect("edit");
        assert_eq!(occupancy_left(&input, &out, &left(), |_| false), Some(0.0));
        let right = Region::Box {
            min: Vec3::new(0.2, -0.2, -0.2),
            max: Vec3::new(0.8, 0.2, 0.2),
        };
        assert_eq!(occupancy_left(&input, &out, &right, |_| false), Some(1.0));
    }

    #[test]
    fn csg_copy_adds_the_shifted_part() {
        let input = two_bars();
        let ops = [Operation::Copy {
            region: left(),
            displacement: Vec3::new(0.0, 0.5, 0.0),
        }];
        let out = proposal(&input, &ops, 0.1).expect("edit");
        // The copy sits above the left bar; the original parts stay.
        assert!(occupied(out.sample(Vec3::new(-0.5, 0.5, 0.0))));
        assert!(!occupied(input.sample(Vec3::new(-0.5, 0.5, 0.0))));
        assert!(occupied(out.sample(Vec3::new(-0.5, 0.0, 0.0))));
        assert!(occupied(out.sample(Vec3::new(0.5, 0.0, 0.0))));
        // Nothing appears above the right bar (outside the copied region).
        assert!(!occupied(out.sample(Vec3::new(0.5, 0.5, 0.0))));
    }

    #[test]
    fn warp_drag_moves_the_handle_toward_the_target() {
        let input = two_bars();
        let handle = Vec3::new(-0.3, 0.0, 0.0);
        let target = Vec3::new(-0.15, 0.0, 0.0);
        let ops = [Operation::Drag { handle, target }];
        let out = proposal(&input, &ops, 0.1).expect("edit");
        // The bar's end now reaches past its old end, close to the target.
        assert!(occupied(out.sample(Vec3::new(-0.2, 0.0, 0.0))));
        assert!(!occupied(input.sample(Vec3::new(-0.2, 0.0, 0.0))));
        assert!(out.sample(target).abs() < 0.04, "{}", out.sample(target));
        // Far away nothing moved.
        let far = Vec3::new(0.6, 0.0, 0.0);
        assert_eq!(out.sample(far), input.sample(far));
    }

    #[test]
    fn warp_resize_stretches_along_the_axis() {
        let input = two_bars();
        let ops = [Operation::Resize {
            region: left(),
            anchor: Vec3::new(-0.7, 0.0, 0.0),
            axis: Vec3::X,
            factor: 1.5,
        }];
        let out = proposal(&input, &ops, 0.1).expect("edit");
        // The left bar (length 0.4 from -0.7) now reaches -0.1.
        assert!(occupied(out.sample(Vec3::new(-0.15, 0.0, 0.0))));
        assert!(!occupied(out.sample(Vec3::new(-0.02, 0.0, 0.0))));
        assert!(occupied(out.sample(Vec3::new(-0.65, 0.0, 0.0))));
    }

    #[test]
    fn warp_resize_shortens_legs_toward_the_anchor() {
        // A post from the floor to a seat; the legs' slab is shortened about the seat's
        // underside, as the suite's "shorten the legs" cases do.
        let input = bar(64, Vec3::new(-0.1, -0.35, -0.1), Vec3::new(0.1, 0.35, 0.1));
        let region = Region::Box {
            min: Vec3::new(-0.5, -0.38, -0.5),
            max: Vec3::new(0.5, -0.027, 0.5),
        };
        let ops = [Operation::Resize {
            region: region.clone(),
            anchor: Vec3::new(0.0, -0.027, 0.0),
            axis: Vec3::Y,
            factor: 0.7,
        }];
        let out = proposal(&input, &ops, 0.1).expect("edit");
        // New bottom: -0.027 + 0.7 * (-0.35 + 0.027) = -0.253.
        assert!(!occupied(out.sample(Vec3::new(0.0, -0.3, 0.0))));
        assert!(occupied(out.sample(Vec3::new(0.0, -0.22, 0.0))));
        assert!(occupied(out.sample(Vec3::new(0.0, 0.3, 0.0))));
        let m = crate::measure::edit_quality::matching(&input, &out, &ops);
        assert!(m.resize_error.expect("resize") < 0.1, "{m:?}");
    }

    #[test]
    fn wavelet_edits_move_cell_values() {
        let s = 8;
        let channels = 2;
        // Channel 0 counts the cell index along x, channel 1 is zero.
        let mut data = vec![0.0; channels * s * s * s];
        for i in 0..s {
            for j in 0..s {
                for k in 0..s {
                    data[(i * s + j) * s + k] = i as f32;
                }
            }
        }
        let x0 = CoarseVolume {
            channels,
            size: s,
            data,
        };
        let empty = [-5.0, 1.0];
        let at = |v: &CoarseVolume, c: usize, i: usize, j: usize, k: usize| {
            v.data[((c * s + i) * s + j) * s + k]
        };
        // Cells 0..3 along x (centres -0.875, -0.625, -0.375, -0.125).
        let region = Region::Box {
            min: Vec3::new(-1.0, -1.0, -1.0),
            max: Vec3::new(-0.5, 1.0, 1.0),
        };
        let deleted = wavelet_edit_coarse(
            &x0,
            &empty,
            &[Operation::Delete {
                region: region.clone(),
            }],
        )
        .expect("delete");
        assert_eq!(at(&deleted, 0, 1, 3, 3), -5.0);
        assert_eq!(at(&deleted, 1, 0, 0, 0), 1.0);
        assert_eq!(at(&deleted, 0, 2, 3, 3), 2.0);
        // Copy by two cells: cells 2 and 3 take the values of cells 0 and 1.
        let copied = wavelet_edit_coarse(
            &x0,
            &empty,
            &[Operation::Copy {
                region,
                displacement: Vec3::new(0.5, 0.0, 0.0),
            }],
        )
        .expect("copy");
        assert_eq!(at(&copied, 0, 2, 1, 1), 0.0);
        assert_eq!(at(&copied, 0, 3, 1, 1), 1.0);
        assert_eq!(at(&copied, 0, 0, 1, 1), 0.0);
        assert_eq!(at(&copied, 0, 4, 1, 1), 4.0);
        assert!(wavelet_edit_coarse(&x0, &[0.0], &[]).is_err());
    }
}
