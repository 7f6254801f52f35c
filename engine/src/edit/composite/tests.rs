use glam::Vec3;

use super::*;
use crate::geometry::primitives::cuboid_sdf;
use crate::ops::Region;

const TRUNC: f32 = 0.1;

/// A TSDF of two boxes joined by a bar, at `n^3`.
fn bench_like(n: usize) -> Volume {
    let grid = Volume::filled(n, 0.0);
    Volume::from_fn(n, |i, j, k| {
        let p = grid.cell_center(i, j, k);
        let seat = cuboid_sdf(p, Vec3::new(-0.6, -0.1, -0.2), Vec3::new(0.6, 0.0, 0.2));
        let leg_a = cuboid_sdf(p, Vec3::new(-0.6, -0.5, -0.2), Vec3::new(-0.5, -0.1, 0.2));
        let leg_b = cuboid_sdf(p, Vec3::new(0.5, -0.5, -0.2), Vec3::new(0.6, -0.1, 0.2));
        seat.min(leg_a).min(leg_b).clamp(-TRUNC, TRUNC)
    })
}

fn delete_leg() -> Vec<Operation> {
    vec![Operation::Delete {
        region: Region::Box {
            min: Vec3::new(0.45, -0.55, -0.25),
            max: Vec3::new(0.65, -0.12, 0.25),
        },
    }]
}

/// The composite in `form`, without the trust region and the zone check (the forms alone).
/// The bench at 64^3, the delete of a leg, and the delete's exact proposal.
fn leg_delete() -> (Volume, Vec<Operation>, Volume) {
    let input = bench_like(64);
    let ops = delete_leg();
    let p = proposal(&input, &ops, TRUNC).expect("proposal");
    (input, ops, p)
}

fn settings(form: CompositeForm) -> CompositeSettings {
    CompositeSettings {
        form,
        max_change_cells: f32::INFINITY,
        min_zone_iou: 0.0,
        ..CompositeSettings::default()
    }
}

#[test]
fn outside_the_zone_the_input_is_kept_bit_for_bit() {
    let (input, ops, p) = leg_delete();
    let before = bench_like(32);
    // A model whose output is wrong everywhere: it must still not leak out of the zone.
    let mut after = bench_like(32);
    for (i, v) in after.data.iter_mut().enumerate() {
        *v = (*v + 0.03 * ((i % 7) as f32 - 3.0)).clamp(-TRUNC, TRUNC);
    }
    let s = CompositeSettings::default();
    let w = zone_weight(&input, &p, &ops, s.seam_band);
    let out = composite(&input, &p, &before, &after, &ops, TRUNC, &s).expect("composite");
    let outside = w.iter().filter(|&&x| x == 0.0).count();
    assert!(
        outside > input.data.len() / 2,
        "the zone is local: {outside} cells outside"
    );
    for (idx, &wi) in w.iter().enumerate() {
        if wi == 0.0 {
            assert_eq!(out.volume.data[idx].to_bits(), input.data[idx].to_bits());
        }
    }
    // The model moves the proposal by at most the trust region (one cell by default).
    let cap = s.max_change_cells * input.voxel_size();
    for (a, b) in out.volume.data.iter().zip(&p.data) {
        assert!((a - b).abs() <= cap + 1e-6, "{a} vs {b}");
    }
    // The delete region itself is emptied by the proposal.
    assert!(out.volume.sample(Vec3::new(0.55, -0.3, 0.0)) > 0.0 || out.report.model_share < 1.0);
}

#[test]
fn the_residual_cancels_the_models_reconstruction_error() {
    let (input, ops, p) = leg_delete();
    // The model reconstructs the bench too thick (a bias of a third of a 32^3 cell) and its
    // edit is exactly the operator on that reconstruction: it adds nothing.
    let before = {
        let mut v = bench_like(32);
        v.data
            .iter_mut()
            .for_each(|x| *x = (*x - 0.02).clamp(-TRUNC, TRUNC));
        v
    };
    let after = proposal(&before, &ops, TRUNC).expect("model edit");
    let residual = composite(
        &input,
        &p,
        &before,
        &after,
        &ops,
        TRUNC,
        &settings(CompositeForm::Residual),
    )
    .expect("residual");
    assert_eq!(residual.report.model_share, 1.0);
    assert!(
        residual.report.mean_change < 1e-6,
        "change {}",
        residual.report.mean_change
    );
    assert_eq!(residual.report.flipped_cells, 0);
    // Replacing the zone by the model's output brings the bias in.
    let replace = composite(
        &input,
        &p,
        &before,
        &after,
        &ops,
        TRUNC,
        &settings(CompositeForm::Replace),
    )
    .expect("replace");
    assert!(
        replace.report.mean_change > 0.005,
        "change {}",
        replace.report.mean_change
    );
    assert!(replace.report.flipped_cells > 0);
}

#[test]
fn a_model_change_that_adds_a_piece_is_refused() {
    let (input, ops, p) = leg_delete();
    let before = bench_like(32);
    // The model's edit leaves a floating blob where the leg was.
    let mut after = proposal(&before, &ops, TRUNC).expect("model edit");
    let grid = Volume::filled(32, 0.0);
    for i in 0..32 {
        for j in 0..32 {
            for k in 0..32 {
                let c = grid.cell_center(i, j, k);
                let blob = c.distance(Vec3::new(0.55, -0.4, 0.0)) - 0.08;
                let idx = after.index(i, j, k);
                after.data[idx] = after.data[idx].min(blob.clamp(-TRUNC, TRUNC));
            }
        }
    }
    // Uncapped and without the zone check, so that only the components check can refuse
    // the blob (the default trust region already keeps the change under a cell).
    let uncapped = CompositeSettings {
        max_change_cells: f32::INFINITY,
        min_zone_iou: 0.0,
        ..CompositeSettings::default()
    };
    let out = composite(&input, &p, &before, &after, &ops, TRUNC, &uncapped).expect("composite");
    assert_eq!(out.report.proposal_components, 1);
    assert!(out.report.components <= out.report.proposal_components);
    assert!(
        out.report.model_share < 1.0,
        "the blob must not pass at full share"
    );
    // The preview of a step with this output shows the result, never the refused blob.
    let compositor = Compositor::new(&input, &p, &before, &ops, TRUNC, uncapped).expect("new");
    let preview = compositor.preview(&after);
    assert_eq!(preview.data, out.volume.data);
    assert!(count_components(&preview, 0.0) <= out.report.proposal_components);
}

#[test]
fn geometry_and_model_modes_give_the_proposal_and_the_decode() {
    let (input, ops, p) = leg_delete();
    let before = bench_like(32);
    let after = proposal(&before, &ops, TRUNC).expect("model edit");
    let geometry = CompositeSettings {
        mode: CompositeMode::Geometry,
        ..CompositeSettings::default()
    };
    let out = composite(&input, &p, &before, &after, &ops, TRUNC, &geometry).expect("geometry");
    assert_eq!(out.volume, p);
    let model = CompositeSettings {
        mode: CompositeMode::Model,
        ..CompositeSettings::default()
    };
    let out = composite(&input, &p, &before, &after, &ops, TRUNC, &model).expect("model");
    assert_eq!(out.volume.n, 64);
    assert_eq!(out.volume, after.resampled(64));
    assert!(CompositeMode::parse("paper").is_err());
    assert_eq!(
        CompositeMode::parse("geometry").expect("parse"),
        CompositeMode::Geometry
    );
    assert!(check_resolution(32, "--res").is_err());
    assert!(check_resolution(300, "--res").is_err());
    assert!(check_resolution(128, "--res").is_ok());
}

#[test]
fn a_model_change_that_undoes_the_edit_is_refused() {
    let (input, ops, p) = leg_delete();
    let before = bench_like(32);
    // The model's "edit" puts the leg back: its change would undo the delete.
    let after = before.clone();
    let unchecked = CompositeSettings {
        max_change_cells: f32::INFINITY,
        min_zone_iou: 0.0,
        ..CompositeSettings::default()
    };
    let undone = composite(&input, &p, &before, &after, &ops, TRUNC, &unchecked).expect("ok");
    assert!(
        undone.volume.sample(Vec3::new(0.55, -0.3, 0.0)) < 0.0,
        "the leg is back"
    );
    // The zone check keeps the delete: the model's share falls until the zone agrees.
    let checked = CompositeSettings {
        max_change_cells: f32::INFINITY,
        ..CompositeSettings::default()
    };
    let kept = composite(&input, &p, &before, &after, &ops, TRUNC, &checked).expect("ok");
    assert!(kept.report.model_share < 1.0);
    assert!(
        kept.volume.sample(Vec3::new(0.55, -0.3, 0.0)) > 0.0,
        "the leg stays deleted"
    );
}
