//! The Select-part tool on the demo bench, whose parts are known analytically
//! (`primitives::demo_bench`, opened from a file so the shape is the boxes themselves):
//! hovering a front leg outlines it with its box; one click on it in the viewport selects at
//! least 90% of that leg's cells and under 5% of the other parts'; Select similar parts
//! (through its button) then holds all four legs and still not the seat; a click on the seat
//! replaces the selection with it and Shift+click adds the leg back. Skipped without a wgpu
//! adapter (listed by `scripts/test.sh`), failing instead when `CNS_REQUIRE_GPU` is set.

use cns_edit_app::editor::{EditorApp, EditorInit};
use cns_edit_app::tools::Tool;
use cns_edit_app::viewport::Marker;
use cns_edit_engine::geometry::{export, primitives};
use cns_edit_engine::measure::occupied;
use cns_edit_tests::editor::{drag, harness_with, has_gpu, screen, wait_idle};
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;
use glam::Vec3;

/// The demo bench's legs and seat, input coordinates.
const LEGS: [(Vec3, Vec3); 4] = [
    primitives::DEMO_BENCH_BOXES[4],
    primitives::DEMO_BENCH_BOXES[5],
    primitives::DEMO_BENCH_BOXES[6],
    primitives::DEMO_BENCH_BOXES[7],
];
const SEAT: (Vec3, Vec3) = primitives::DEMO_BENCH_BOXES[0];

/// Solid cells of the document whose centres lie in each of `boxes` (input coordinates), and
/// the solid cells in none of them.
fn solid_cells(
    harness: &Harness<'static, EditorApp>,
    boxes: &[(Vec3, Vec3)],
) -> (Vec<Vec<usize>>, Vec<usize>) {
    let doc = harness.state().document();
    let volume = &doc.current().volume;
    let frame = doc.frame;
    let boxes: Vec<(Vec3, Vec3)> = boxes
        .iter()
        .map(|&(lo, hi)| {
            (
                frame.canonical_from_input(lo),
                frame.canonical_from_input(hi),
            )
        })
        .collect();
    let mut inside = vec![Vec::new(); boxes.len()];
    let mut rest = Vec::new();
    for c in (0..volume.data.len()).filter(|&c| occupied(volume.data[c])) {
        let p = volume.center_of_index(c);
        match boxes
            .iter()
            .position(|(lo, hi)| p.cmpge(lo.min(*hi)).all() && p.cmple(lo.max(*hi)).all())
        {
            Some(b) => inside[b].push(c),
            None => rest.push(c),
        }
    }
    (inside, rest)
}

/// How many of `cells` the region holds.
fn held(harness: &Harness<'static, EditorApp>, cells: &[usize]) -> usize {
    let mask = harness.state().tools().mask.cells();
    cells.iter().filter(|&&c| mask[c]).count()
}

/// Clicks world point `p` (canonical coordinates) in the viewport, with Shift when `shift`.
fn click(harness: &mut Harness<'static, EditorApp>, p: Vec3, shift: bool) {
    let at = screen(harness, p);
    let modifiers = if shift {
        eframe::egui::Modifiers::SHIFT
    } else {
        eframe::egui::Modifiers::NONE
    };
    harness.event(eframe::egui::Event::ModifiersChanged(modifiers));
    drag(harness, at, at, 0);
    harness.event(eframe::egui::Event::ModifiersChanged(
        eframe::egui::Modifiers::NONE,
    ));
    harness.step();
}

#[test]
fn one_click_selects_a_leg_and_similar_parts_the_other_legs() {
    let test = "one_click_selects_a_leg_and_similar_parts_the_other_legs";
    if !has_gpu(test) {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("demo-bench.obj");
    export::save_mesh(&primitives::demo_bench(), &path, false).expect("obj written");
    let mut init = EditorInit::new(None).expect("init");
    init.open = Some(path);
    let mut harness = harness_with(init);
    wait_idle(&mut harness);
    harness.get_by_label("Select part").click();
    harness.run_steps(2);
    assert_eq!(harness.state().tools().tool, Tool::Part);

    let mut boxes = LEGS.to_vec();
    boxes.push(SEAT);
    let (inside, rest) = solid_cells(&harness, &boxes);
    let legs = &inside[..4];
    let seat = &inside[4];
    for (b, cells) in inside.iter().enumerate() {
        assert!(cells.len() > 50, "box {b} has {} solid cells", cells.len());
    }
    // The front leg nearest the camera: its centre's screen point lands on its surface.
    let frame = harness.state().document().frame;
    let camera = harness.state().camera_eye();
    let leg = (0..4)
        .min_by(|&a, &b| {
            let d = |l: usize| {
                frame
                    .canonical_from_input(0.5 * (LEGS[l].0 + LEGS[l].1))
                    .distance(camera)
            };
            d(a).total_cmp(&d(b))
        })
        .expect("four legs");
    let centre = frame.canonical_from_input(0.5 * (LEGS[leg].0 + LEGS[leg].1));
    // Hovering outlines the leg with its box before any click.
    harness.hover_at(screen(&harness, centre));
    harness.run_steps(2);
    let (lo, hi) = (
        frame.canonical_from_input(LEGS[leg].0),
        frame.canonical_from_input(LEGS[leg].1),
    );
    let (lo, hi) = (lo.min(hi), lo.max(hi));
    let cell = 2.0 / harness.state().document().current().volume.n as f32;
    let outlined = harness.state().markers().iter().any(|m| {
        matches!(m, Marker::Box { min, max, .. }
            if (*min - lo).abs().max_element() <= cell && (*max - hi).abs().max_element() <= cell)
    });
    assert!(
        outlined,
        "the hovered leg is outlined: {:?}",
        harness.state().markers()
    );
    click(&mut harness, centre, false);
    let others: usize = (0..4)
        .filter(|&l| l != leg)
        .map(|l| legs[l].len())
        .sum::<usize>()
        + seat.len()
        + rest.len();
    let others_held: usize = (0..4)
        .filter(|&l| l != leg)
        .map(|l| held(&harness, &legs[l]))
        .sum::<usize>()
        + held(&harness, seat)
        + held(&harness, &rest);
    let own = held(&harness, &legs[leg]);
    eprintln!(
        "leg {leg}: {own} of its {} cells, {others_held} of the other {others} cells",
        legs[leg].len()
    );
    assert!(
        own * 10 >= legs[leg].len() * 9,
        "the click selects {own} of the leg's {} cells",
        legs[leg].len()
    );
    assert!(
        others_held * 20 < others,
        "the click selects {others_held} of the other parts' {others} cells"
    );

    // Select similar parts: all four legs, not the seat.
    harness.get_by_label("Select similar parts").click();
    harness.run_steps(2);
    for (l, cells) in legs.iter().enumerate() {
        let got = held(&harness, cells);
        assert!(
            got * 10 >= cells.len() * 9,
            "leg {l}: {got} of {} cells",
            cells.len()
        );
    }
    let seat_held = held(&harness, seat);
    assert!(
        seat_held * 20 < seat.len(),
        "the seat: {seat_held} of {}",
        seat.len()
    );

    // A plain click on the seat replaces the selection with it; Shift+click on the leg adds
    // the leg back.
    let seat_top = frame.canonical_from_input(Vec3::new(0.0, 0.03, 0.0));
    click(&mut harness, seat_top, false);
    let seat_held = held(&harness, seat);
    assert!(
        seat_held * 10 >= seat.len() * 9,
        "the seat: {seat_held} of {}",
        seat.len()
    );
    assert_eq!(held(&harness, &legs[leg]), 0, "replaced, not added");
    click(&mut harness, centre, true);
    assert!(
        held(&harness, &legs[leg]) * 10 >= legs[leg].len() * 9,
        "Shift adds"
    );
    assert!(
        held(&harness, seat) * 10 >= seat.len() * 9,
        "and keeps the seat"
    );
}
