use super::*;
use crate::cns::CnsConfig;
use crate::cns::test_support::tiny_unet;
use crate::diffusion::{NoiseSchedule, ScheduleConfig, SeededRng, randn};
use crate::geometry::primitives;
use candle_core::{DType, Device};

/// F of the tiny U-Net is 8^3 for an 8^3 input; the TSDF is a 32^3 sphere of radius 0.5.
fn setup() -> (
    crate::model::UNet,
    NoiseSchedule,
    Tensor,
    Tensor,
    Volume,
    EditGrid,
) {
    let unet = tiny_unet();
    let schedule = NoiseSchedule::new(ScheduleConfig::default()).expect("schedule");
    let dev = Device::Cpu;
    let mut rng = SeededRng::new(3);
    let x0 = randn(&mut rng, (1, 2, 8, 8, 8), DType::F32, &dev).expect("x0");
    let z0 = randn(&mut rng, (1, 8), DType::F32, &dev).expect("z0");
    let proto = Volume::filled(32, 0.0);
    let tsdf = Volume::from_fn(32, |i, j, k| {
        primitives::sphere_sdf(proto.cell_center(i, j, k), Vec3::ZERO, 0.5).clamp(-0.1, 0.1)
    });
    (unet, schedule, x0, z0, tsdf, EditGrid::new(32, 8))
}

fn left_box() -> Region {
    Region::Box {
        min: Vec3::new(-0.5, -0.25, -0.25),
        max: Vec3::new(-0.25, 0.25, 0.25),
    }
}

#[test]
fn bad_specs_fail_before_any_work() {
    let grid = EditGrid::new(32, 8);
    let outside = Region::Box {
        min: Vec3::splat(2.0),
        max: Vec3::splat(3.0),
    };
    assert!(validate(&Operation::Delete { region: outside }, &grid).is_err());
    assert!(
        validate(
            &Operation::Copy {
                region: left_box(),
                displacement: Vec3::ZERO
            },
            &grid
        )
        .is_err()
    );
    let resize = Operation::Resize {
        region: left_box(),
        anchor: Vec3::ZERO,
        axis: Vec3::X,
        factor: 1.0,
    };
    assert!(validate(&resize, &grid).is_err());
    let rotate = Operation::Rotate {
        region: left_box(),
        pivot: Vec3::ZERO,
        axis: Vec3::Y,
        angle_degrees: 0.0,
    };
    assert!(validate(&rotate, &grid).is_err());
    for (angle, ok) in [
        (360.0, false),
        (-720.0, false),
        (1e9, false),
        (359.0, true),
        (-90.0, true),
    ] {
        let turn = Operation::Rotate {
            region: left_box(),
            pivot: Vec3::ZERO,
            axis: Vec3::Y,
            angle_degrees: angle,
        };
        let result = validate(&turn, &grid);
        assert_eq!(result.is_ok(), ok, "{angle}: {result:?}");
        if let Err(e) = result {
            assert!(e.to_string().contains("whole turn"), "{e}");
        }
    }
    assert!(validate(&Operation::Delete { region: left_box() }, &grid).is_ok());
}

#[test]
fn operators_build_the_designed_targets() {
    let (unet, schedule, x0, z0, tsdf, grid) = setup();
    let session =
        CnsSession::new(&unet, &schedule, &x0, &z0, CnsConfig::default()).expect("session");
    let source = left_box().feature_cells(&grid);
    assert!(!source.is_empty());
    let cell = grid.feature_cell_size();

    // Copy: the region's cells shifted by the displacement, V = F0 at the region.
    let shift = Vec3::new(3.0 * cell, 0.0, 0.0);
    let copy = Operation::Copy {
        region: left_box(),
        displacement: shift,
    };
    let t = targets(&copy, &session, &grid, &tsdf, 0.1).expect("copy targets");
    assert_eq!(t.points.len(), source.len());
    assert!((t.points[0] - (source[0] + Vec3::new(3.0, 0.0, 0.0))).length() < 1e-5);
    let expected = session.f0_at(&source).expect("f0");
    let diff = (t.values.clone() - expected)
        .expect("sub")
        .abs()
        .expect("abs")
        .max_all()
        .expect("max");
    assert!(diff.to_scalar::<f32>().expect("f") < 1e-6);

    // Delete: the region's cells, V from empty space (outside the sphere).
    let del = targets(
        &Operation::Delete { region: left_box() },
        &session,
        &grid,
        &tsdf,
        0.1,
    )
    .expect("delete targets");
    assert_eq!(del.points, source);
    let offset = empty_offset(&source, &grid, &tsdf, 0.1).expect("empty space");
    assert!(
        source
            .iter()
            .all(|c| tsdf.sample(grid.world_from_feature(*c + offset)) >= 0.099)
    );

    // Resize x2 along x about the box's left face: twice the cells along x.
    let resize = Operation::Resize {
        region: left_box(),
        anchor: Vec3::new(-0.5, 0.0, 0.0),
        axis: Vec3::X,
        factor: 2.0,
    };
    let r = targets(&resize, &session, &grid, &tsdf, 0.1).expect("resize targets");
    assert_eq!(r.points.len(), 2 * source.len());

    // Rotate 90 degrees about y through the origin: the same number of cells, moved to +z.
    let rotate = Operation::Rotate {
        region: left_box(),
        pivot: Vec3::ZERO,
        axis: Vec3::Y,
        angle_degrees: 90.0,
    };
    let rt = targets(&rotate, &session, &grid, &tsdf, 0.1).expect("rotate targets");
    assert_eq!(rt.points.len(), source.len());
    let centre = rt
        .points
        .iter()
        .fold(Vec3::ZERO, |a, p| a + grid.world_from_feature(*p))
        / rt.points.len() as f32;
    assert!(
        centre.z > 0.25 && centre.x.abs() < 0.1,
        "rotated centre {centre}"
    );

    // Cut-paste: the pasted cells plus the cut cells it does not cover.
    // A region two cells wide along x, moved by one cell: one column overlaps.
    let wide = Region::Box {
        min: Vec3::new(-0.5, -0.25, -0.25),
        max: Vec3::new(0.0, 0.25, 0.25),
    };
    let wide_cells = wide.feature_cells(&grid).len();
    let cp = Operation::CutPaste {
        region: wide,
        displacement: Vec3::new(cell, 0.0, 0.0),
    };
    let c = targets(&cp, &session, &grid, &tsdf, 0.1).expect("cut-paste targets");
    assert_eq!(c.points.len(), wide_cells + wide_cells / 2);
    assert_eq!(c.values.dims()[1], c.points.len());
}

#[test]
fn specs_round_trip_as_json() {
    let op = Operation::Resize {
        region: left_box(),
        anchor: Vec3::ZERO,
        axis: Vec3::X,
        factor: 1.5,
    };
    let json = serde_json::to_string(&op).expect("serialises");
    assert!(json.contains("\"op\":\"resize\""), "{json}");
    assert_eq!(
        serde_json::from_str::<Operation>(&json).expect("parses"),
        op
    );
}

/// F with channels (x, y, z) of each cell: a feature that names its position.
fn position_volume(n: usize, shift_x: f32) -> Tensor {
    let mut data = vec![0f32; 3 * n * n * n];
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let cell = (i * n + j) * n + k;
                data[cell] = i as f32 - shift_x;
                data[n * n * n + cell] = j as f32;
                data[2 * n * n * n + cell] = k as f32;
            }
        }
    }
    Tensor::from_vec(data, (1, 3, n, n, n), &Device::Cpu).expect("volume")
}

#[test]
fn drag_tracks_the_moved_feature_and_never_overshoots() {
    let f0 = position_volume(8, 0.0);
    let handle = Vec3::new(2.0, 3.0, 3.0);
    let drag = drag::DragState::new(handle, Vec3::new(2.3, 3.0, 3.0), &f0, 0.5).expect("drag");
    assert!(drag.arrived(), "0.3 cells away is within the tolerance");
    let mut drag = drag::DragState::new(handle, Vec3::new(6.0, 3.0, 3.0), &f0, 0.5).expect("drag");
    // The first step keeps P_0 = A; supervision moves the patch one cell toward the target.
    drag.track(&f0).expect("tracks");
    assert_eq!(drag.point(), handle);
    let s = drag.supervision(&f0).expect("targets");
    assert_eq!(s.points.len(), drag::ball_offsets(drag::R1).len());
    assert_eq!(drag::ball_offsets(drag::R1).len(), 7);
    assert!(s.points.contains(&(handle + Vec3::X)));
    // F moved by one cell in x: tracking follows the handle's feature.
    let moved = position_volume(8, 1.0);
    drag.track(&moved).expect("tracks");
    assert_eq!(drag.point(), handle + Vec3::X);
    assert!(!drag.arrived());
    // Close to the target the step shrinks to the remaining distance.
    let mut near =
        drag::DragState::new(handle, handle + Vec3::new(0.7, 0.0, 0.0), &f0, 0.5).expect("drag");
    near.track(&f0).expect("tracks");
    let s = near.supervision(&f0).expect("targets");
    assert!(s.points.contains(&(handle + Vec3::new(0.7, 0.0, 0.0))));
}
