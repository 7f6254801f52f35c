//! The editor's panels: the menu bar (from [`super::Command`]), the tools panel with its
//! operation settings and Apply, the job panel (progress and Cancel), the history and the
//! status bar.

use super::jobs::kind_label;
use super::*;
use cns_edit_engine::measure::edit_quality::SYMMETRIC_IOU;

impl EditorApp {
    pub(super) fn menu_ui(&mut self, ui: &mut egui::Ui) {
        egui::MenuBar::new().ui(ui, |ui| {
            for (menu, items) in commands::MENUS {
                ui.menu_button(menu, |ui| {
                    for item in items {
                        match item {
                            Some(command) => self.command_button(ui, *command),
                            None => {
                                ui.separator();
                            }
                        }
                        if *item == Some(Command::Open) {
                            self.recent_menu(ui);
                        }
                        if *item == Some(Command::SaveAs) {
                            ui.separator();
                            self.session_dialogs(ui);
                        }
                    }
                    if menu == "View" {
                        ui.checkbox(&mut self.viewport.settings.show_grid, "Ground grid");
                    }
                });
            }
        });
    }

    pub(super) fn tools_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("Tools");
        ui.horizontal_wrapped(|ui| {
            for tool in Tool::ALL {
                ui.selectable_value(&mut self.tools.tool, tool, tool.label())
                    .on_hover_text(tool.help());
            }
        });
        ui.separator();
        match self.tools.tool {
            Tool::Brush | Tool::Box => {
                ui.add(
                    egui::Slider::new(&mut self.tools.brush_radius, crate::settings::BRUSH_RADIUS)
                        .text("Radius"),
                );
                ui.checkbox(&mut self.tools.erase, "Erase");
            }
            Tool::Drag => match self.tools.drag {
                Some(d) => {
                    ui.label(format!(
                        "Handle ({:.2}, {:.2}, {:.2}) -> target ({:.2}, {:.2}, {:.2})",
                        d.handle.x, d.handle.y, d.handle.z, d.target.x, d.target.y, d.target.z
                    ));
                    if let Some(d) = &mut self.tools.drag {
                        vec3_ui(ui, "Target", &mut d.target);
                    }
                }
                None => {
                    ui.label("Press on the surface to place a handle.");
                }
            },
            Tool::Part => {
                ui.checkbox(&mut self.tools.erase, "Erase");
                self.command_button(ui, Command::SelectSimilarParts);
            }
            Tool::Orbit | Tool::Pivot => {}
        }
        if let Some((axis, iou)) = self.mirror_plane {
            let mut on = self.symmetry.is_some();
            let toggle = ui
                .checkbox(&mut on, format!("Symmetric (mirror in {})", axis.name()))
                .on_hover_text(format!(
                    "Every edit is mirrored across the plane {} = 0 and the result kept \
                     symmetric where it changed; the region, handles and gizmos show their \
                     mirror images. This shape's mirror IoU about that plane: {iou:.3} (on by \
                     default from {SYMMETRIC_IOU}).",
                    axis.name()
                ));
            if toggle.changed() {
                self.set_symmetry(on.then_some(axis));
            }
        }
        ui.label(format!("Region: {} cells", self.tools.mask.count()));
        if ui.button("Clear region").clicked() {
            self.tools.mask.clear();
        }
        ui.separator();
        ui.heading("Operation");
        if self.tools.tool == Tool::Drag {
            ui.label("Drag: move the handle to the target.");
        } else {
            ui.horizontal_wrapped(|ui| {
                for op in RegionOp::ALL {
                    ui.selectable_value(&mut self.tools.op, op, op.label())
                        .on_hover_text(op.help());
                }
            });
            match self.tools.op {
                RegionOp::Delete => {}
                RegionOp::Copy | RegionOp::CutPaste => {
                    vec3_ui(ui, "Displacement", &mut self.tools.displacement);
                }
                RegionOp::Resize | RegionOp::Rotate => {
                    let mut pivot = self.tools.pivot_or_center().unwrap_or(Vec3::ZERO);
                    let before = pivot;
                    let name = if self.tools.op == RegionOp::Resize {
                        "Anchor"
                    } else {
                        "Pivot"
                    };
                    vec3_ui(ui, name, &mut pivot);
                    if pivot != before {
                        self.tools.pivot = Some(pivot);
                    }
                    ui.horizontal(|ui| {
                        ui.label("Axis");
                        for axis in [Axis::X, Axis::Y, Axis::Z] {
                            ui.selectable_value(&mut self.tools.axis, axis, axis.label());
                        }
                    });
                    // The gizmo edits the same value: its hint tells how.
                    let hint = self.tools.gizmo().map(Gizmo::hint);
                    let slider = if self.tools.op == RegionOp::Resize {
                        egui::Slider::new(&mut self.tools.factor, tools::FACTOR_RANGE)
                            .text("Factor")
                    } else {
                        egui::Slider::new(&mut self.tools.angle_degrees, tools::ANGLE_RANGE)
                            .text("Angle °")
                    };
                    let slider = ui.add(slider);
                    if let Some(hint) = hint {
                        slider.on_hover_text(hint);
                    }
                }
            }
        }
        ui.separator();
        let busy = self.is_busy();
        ui.add_enabled_ui(!busy, |ui| {
            ui.horizontal(|ui| {
                if ui
                    .add(egui::Button::new("Apply").min_size(egui::vec2(120.0, 28.0)))
                    .on_hover_text("Send the edit to the engine")
                    .clicked()
                {
                    self.apply();
                }
                egui::ComboBox::from_id_salt("edit_mode")
                    .selected_text(mode_label(self.edit_mode))
                    .show_ui(ui, |ui| {
                        for mode in CompositeMode::ALL {
                            ui.selectable_value(&mut self.edit_mode, mode, mode_label(mode))
                                .on_hover_text(mode_help(mode));
                        }
                    })
                    .response
                    .on_hover_text("What the result is made of");
            });
            if let Some(report) = &self.model_fit
                && let Some(why) = &report.unfamiliar
                && self.edit_mode != CompositeMode::Geometry
            {
                let text = jobs::unfamiliar_message(&report.category, why);
                ui.colored_label(
                    ui.visuals().warn_fg_color,
                    "The model does not know this shape well.",
                )
                .on_hover_text(text);
                if ui
                    .button("Use Geometry only")
                    .on_hover_text("Edit without the model: the exact geometric edit alone")
                    .clicked()
                {
                    self.edit_mode = CompositeMode::Geometry;
                }
            }
        });
        self.job_ui(ui);
    }

    pub(super) fn job_ui(&mut self, ui: &mut egui::Ui) {
        if let Some((stage, fraction)) = &self.load_progress {
            ui.add(
                egui::ProgressBar::new(*fraction)
                    .text(format!("Reading: {stage}"))
                    .animate(true),
            );
        }
        let Some(job) = self.engine.as_ref().and_then(|e| e.running().cloned()) else {
            return;
        };
        let fraction = if job.max_steps > 0 {
            job.step as f32 / job.max_steps as f32
        } else {
            0.0
        };
        let what = kind_label(&job.kind);
        let loss = match (&job.kind, job.loss) {
            (JobKind::Edit(_), Some(loss)) if job.step > 0 => format!(" · loss {loss:.4}"),
            _ => String::new(),
        };
        let text = match job.kind {
            JobKind::Edit(_) if job.step == 0 && job.loss.is_some() => {
                format!("{what}: the geometric proposal, the model next")
            }
            _ => format!("{what}: step {}/{}{loss}", job.step, job.max_steps),
        };
        ui.add(egui::ProgressBar::new(fraction).text(text).animate(true));
        if let Some(preview) = self.engine.as_ref().and_then(|e| e.preview.as_ref()) {
            ui.label(format!("Preview: {} triangles", preview.triangles.len()));
        }
        let cancel = egui::Button::new(if job.cancelling {
            "Cancelling…"
        } else {
            "Cancel"
        })
        .shortcut_text("Esc");
        if ui.add_enabled(!job.cancelling, cancel).clicked() {
            self.cancel();
        }
    }

    pub(super) fn history_ui(&mut self, ui: &mut egui::Ui) {
        ui.heading("History");
        let busy = self.is_busy();
        ui.horizontal(|ui| {
            let ctx = ui.ctx().clone();
            for command in [Command::Undo, Command::Redo] {
                let shortcut = command
                    .shortcut()
                    .map(|s| ctx.format_shortcut(&s))
                    .unwrap_or_default();
                if ui
                    .add_enabled(
                        self.command_enabled(command),
                        egui::Button::new(command.label()),
                    )
                    .on_hover_text(shortcut)
                    .clicked()
                {
                    self.run_command(command, &ctx);
                }
            }
        });
        ui.separator();
        let current = self.doc.history.current_index();
        let mut jump = None;
        egui::ScrollArea::vertical().show(ui, |ui| {
            for (index, entry) in self.doc.history.entries().iter().enumerate() {
                let text = format!("{}. {}", index + 1, entry.label);
                if ui
                    .add_enabled(!busy, egui::Button::selectable(index == current, text))
                    .clicked()
                {
                    jump = Some(index);
                }
            }
        });
        if let Some(index) = jump
            && self.doc.history.jump(index)
        {
            self.show_current(false);
        }
    }

    pub(super) fn status_ui(&self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            ui.label(self.tools.tool.help());
            ui.separator();
            if let Some(gizmo) = self.tools.gizmo() {
                ui.label(gizmo.hint());
                ui.separator();
            }
            let state = self.doc.current();
            let encoded = if state.shape.is_some() {
                "encoded"
            } else if self.engine.is_some() {
                "not encoded"
            } else {
                "view only"
            };
            let dirty = if self.doc.is_dirty() {
                " · unsaved"
            } else {
                ""
            };
            ui.label(format!("{}³ TSDF, {encoded}{dirty}", state.volume.n));
            if let Some(report) = &self.model_fit {
                ui.separator();
                let text = format!("Model fit IoU {:.2}", report.fit.recon_iou);
                let hover = match &report.unfamiliar {
                    Some(why) => jobs::unfamiliar_message(&report.category, why),
                    None => format!(
                        "How well the {} model reconstructs this shape (occupancy IoU of its \
                         decode at the model's resolution){}{}: within what it knows",
                        report.category,
                        report
                            .fit
                            .code_distance
                            .map_or(String::new(), |d| format!(", code distance {d:.2}")),
                        report.fit.denoising_error.map_or(String::new(), |e| {
                            format!(
                                ", denoising error {e:.3}{}",
                                report
                                    .fit
                                    .relative_error
                                    .map_or(String::new(), |r| format!(" ({r:.3} of its energy)"))
                            )
                        })
                    ),
                };
                if report.unfamiliar.is_some() {
                    ui.colored_label(
                        ui.visuals().warn_fg_color,
                        format!("{text} · unfamiliar shape"),
                    )
                    .on_hover_text(hover);
                } else {
                    ui.label(text).on_hover_text(hover);
                }
            }
            if let Some(size) = self.doc.size_in_input_units() {
                ui.separator();
                ui.label(format!(
                    "Size {} × {} × {}",
                    length(size.x),
                    length(size.y),
                    length(size.z)
                ))
                .on_hover_text(
                    "The shape's bounding box (x × y × z) in the units of the file it came from",
                );
            }

            if let Some(notice) = &self.adapter_notice {
                ui.separator();
                ui.colored_label(ui.visuals().warn_fg_color, notice);
            }
        });
    }
}

/// A length with four significant digits, without trailing zeros ("4", "0.1234", "1235").
pub(super) fn length(v: f32) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
    let text = format!("{v:.digits$}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        text
    }
}

pub(super) fn mode_label(mode: CompositeMode) -> &'static str {
    match mode {
        CompositeMode::Composite => "Composite",
        CompositeMode::Geometry => "Geometry only",
        CompositeMode::Model => "Model (whole shape)",
    }
}

/// What `mode` does, for its tooltip.
pub(super) fn mode_help(mode: CompositeMode) -> &'static str {
    match mode {
        CompositeMode::Composite => {
            "The exact geometric edit, with the model's change blended in around it; \
             the rest of the shape stays exactly as it was"
        }
        CompositeMode::Geometry => "The exact geometric edit alone (no model)",
        CompositeMode::Model => {
            "The model's decode of the whole edited shape (the paper's way; it may change \
             parts you did not touch)"
        }
    }
}

/// Three drag values for a vector.
pub(super) fn vec3_ui(ui: &mut egui::Ui, label: &str, v: &mut Vec3) {
    ui.horizontal(|ui| {
        ui.label(label);
        for (c, name) in [(&mut v.x, "x"), (&mut v.y, "y"), (&mut v.z, "z")] {
            ui.add(
                egui::DragValue::new(c)
                    .speed(0.01)
                    .range(-2.0..=2.0)
                    .prefix(format!("{name} ")),
            );
        }
    });
}

#[cfg(test)]
mod tests {
    use super::length;

    #[test]
    fn lengths_show_four_significant_digits() {
        assert_eq!(length(4.0), "4");
        assert_eq!(length(3.98765), "3.988");
        assert_eq!(length(0.123456), "0.1235");
        assert_eq!(length(1234.56), "1235");
        assert_eq!(length(250000.0), "250000");
        assert_eq!(length(0.0), "0");
    }
}
