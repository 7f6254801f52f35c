//! The command palette (Ctrl+Shift+P) and the Keyboard shortcuts window, both over the one
//! list of commands ([`Command::ALL`]): the palette filters it by the words typed (every word
//! must appear in a command's label or help), Up/Down choose, Enter runs the chosen command
//! through [`EditorApp::run_command`], Esc closes; commands that cannot run now are shown
//! greyed and are not run.

use super::*;

/// The open palette: what is typed and which match is chosen.
#[derive(Clone, Debug, Default)]
pub struct Palette {
    /// The filter text.
    pub query: String,
    /// Index into the matches.
    pub selected: usize,
    /// The text field has had its focus request (once, when the palette opened).
    focused: bool,
}

/// The commands whose label or help holds every word of `query` (case-insensitive), those
/// whose label starts with the query first, then in menu order.
pub fn matches(query: &str) -> Vec<Command> {
    let query = query.trim().to_lowercase();
    let words: Vec<&str> = query.split_whitespace().collect();
    let mut found: Vec<(bool, usize, Command)> = Command::ALL
        .into_iter()
        .enumerate()
        .filter_map(|(i, c)| {
            let label = c.label().to_lowercase();
            let text = format!("{label} {}", c.help().to_lowercase());
            words
                .iter()
                .all(|w| text.contains(w))
                .then(|| (!label.starts_with(&query), i, c))
        })
        .collect();
    found.sort_by_key(|&(later, i, _)| (later, i));
    found.into_iter().map(|(_, _, c)| c).collect()
}

impl EditorApp {
    /// The palette, if open.
    pub fn palette(&self) -> Option<&Palette> {
        self.palette.as_ref()
    }

    /// Whether the Keyboard shortcuts window is open.
    pub fn shortcuts_window_open(&self) -> bool {
        self.shortcuts_window
    }

    pub(super) fn palette_ui(&mut self, ctx: &egui::Context) {
        let Some(palette) = &mut self.palette else {
            return;
        };
        let found = matches(&palette.query);
        palette.selected = palette.selected.min(found.len().saturating_sub(1));
        let (mut run, mut close) = (None, false);
        ctx.input_mut(|i| {
            if i.consume_key(egui::Modifiers::NONE, egui::Key::Escape) {
                close = true;
            }
            if i.consume_key(egui::Modifiers::NONE, egui::Key::ArrowDown) {
                palette.selected = (palette.selected + 1).min(found.len().saturating_sub(1));
            }
            if i.consume_key(egui::Modifiers::NONE, egui::Key::ArrowUp) {
                palette.selected = palette.selected.saturating_sub(1);
            }
            if i.consume_key(egui::Modifiers::NONE, egui::Key::Enter) {
                run = found.get(palette.selected).copied();
            }
        });
        let enabled: Vec<bool> = found.iter().map(|&c| self.command_enabled(c)).collect();
        let Some(palette) = &mut self.palette else {
            return;
        };
        egui::Window::new("Command palette")
            .title_bar(false)
            .collapsible(false)
            .resizable(false)
            .fixed_size([420.0, 0.0])
            .anchor(egui::Align2::CENTER_TOP, egui::vec2(0.0, 60.0))
            .show(ctx, |ui| {
                let field = ui.add(
                    egui::TextEdit::singleline(&mut palette.query)
                        .hint_text("Type a command")
                        .desired_width(f32::INFINITY),
                );
                if !palette.focused {
                    field.request_focus();
                    palette.focused = true;
                }
                if field.changed() {
                    palette.selected = 0;
                }
                ui.separator();
                if found.is_empty() {
                    ui.weak("No command matches");
                }
                for (i, (&command, &on)) in found.iter().zip(&enabled).enumerate() {
                    let mut text = command.label().to_owned();
                    if let Some(s) = command.shortcut() {
                        text = format!("{text}    {}", ctx.format_shortcut(&s));
                    }
                    let row = ui
                        .add_enabled(on, egui::Button::selectable(i == palette.selected, text))
                        .on_hover_text(command.help());
                    if row.clicked() {
                        run = Some(command);
                    }
                }
            });
        if let Some(command) = run {
            if self.command_enabled(command) {
                self.palette = None;
                self.run_command(command, ctx);
            } else {
                self.notifications.push(
                    Level::Info,
                    format!("{} cannot run now", command.label().trim_end_matches('…')),
                );
            }
        } else if close {
            self.palette = None;
        }
    }

    pub(super) fn shortcuts_window_ui(&mut self, ctx: &egui::Context) {
        let mut open = self.shortcuts_window;
        egui::Window::new("Keyboard shortcuts")
            .open(&mut open)
            .collapsible(false)
            .resizable(false)
            .show(ctx, |ui| {
                egui::Grid::new("shortcuts")
                    .num_columns(2)
                    .striped(true)
                    .show(ui, |ui| {
                        for command in Command::ALL {
                            if let Some(s) = command.shortcut() {
                                ui.label(command.label());
                                ui.monospace(ctx.format_shortcut(&s));
                                ui.end_row();
                            }
                        }
                        for (what, how) in VIEWPORT_GESTURES {
                            ui.label(what);
                            ui.monospace(how);
                            ui.end_row();
                        }
                    });
            });
        self.shortcuts_window = open;
    }
}

/// The viewport's mouse gestures, for the Keyboard shortcuts window.
const VIEWPORT_GESTURES: [(&str, &str); 4] = [
    (
        "Orbit the camera",
        "Middle or right drag (left with the Orbit tool)",
    ),
    ("Pan the camera", "Shift + middle or right drag"),
    ("Zoom towards the cursor", "Scroll, Ctrl + scroll, pinch"),
    (
        "Paint the region (Brush)",
        "Left drag (Erase in Tools unpaints)",
    ),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_word_must_match_and_label_prefixes_come_first() {
        assert_eq!(matches("undo"), [Command::Undo]);
        assert_eq!(matches("REDO"), [Command::Redo]);
        assert_eq!(matches("")[..], Command::ALL[..]);
        assert_eq!(matches("region delete"), [Command::DeleteRegion]);
        assert!(matches("no such command").is_empty());
        // "fr" starts "Frame shape"; other commands mention it nowhere.
        assert_eq!(matches("fr").first(), Some(&Command::FrameShape));
        // Help text counts: "history" is in Undo's and Redo's help.
        assert_eq!(matches("history"), [Command::Undo, Command::Redo]);
    }
}
