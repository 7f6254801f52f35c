//! Every command of the editor's menus and shortcuts, in one list ([`Command`]): its label,
//! shortcut, whether it can run now and what it does. The menus, the keyboard, the command
//! palette and the buttons beside the history all go through [`EditorApp::run_command`], so a
//! command behaves the same however it is given.

use super::*;

/// A command of the menus and the keyboard.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Command {
    /// Open a mesh, voxel, latent or session file (a dialog).
    Open,
    /// Save the shape (mesh, latent) or the session (a dialog).
    SaveAs,
    /// Quit (asks first when there are unsaved changes).
    Quit,
    /// Step back in the history.
    Undo,
    /// Step forward in the history.
    Redo,
    /// Delete the painted region (with the region tools' region, whatever tool is active).
    DeleteRegion,
    /// Clear the painted region.
    ClearRegion,
    /// Add the parts alike those in the region (the other legs).
    SelectSimilarParts,
    /// Cancel the running job.
    Cancel,
    /// Frame the shape in the viewport.
    FrameShape,
    /// Save the viewport as a PNG (a dialog).
    SaveScreenshot,
    /// Open the command palette (type to find any command).
    CommandPalette,
    /// Show every shortcut and viewport gesture.
    KeyboardShortcuts,
}

/// The menus and the commands in each, in order (`None`: a separator).
pub const MENUS: [(&str, &[Option<Command>]); 4] = [
    (
        "File",
        &[
            Some(Command::Open),
            Some(Command::SaveAs),
            None,
            Some(Command::Quit),
        ],
    ),
    (
        "Edit",
        &[
            Some(Command::Undo),
            Some(Command::Redo),
            None,
            Some(Command::DeleteRegion),
            Some(Command::ClearRegion),
            Some(Command::SelectSimilarParts),
            Some(Command::Cancel),
        ],
    ),
    (
        "View",
        &[Some(Command::FrameShape), Some(Command::SaveScreenshot)],
    ),
    (
        "Help",
        &[
            Some(Command::CommandPalette),
            Some(Command::KeyboardShortcuts),
        ],
    ),
];

impl Command {
    /// Every command.
    pub const ALL: [Command; 13] = [
        Self::Open,
        Self::SaveAs,
        Self::Quit,
        Self::Undo,
        Self::Redo,
        Self::DeleteRegion,
        Self::ClearRegion,
        Self::SelectSimilarParts,
        Self::Cancel,
        Self::FrameShape,
        Self::SaveScreenshot,
        Self::CommandPalette,
        Self::KeyboardShortcuts,
    ];

    /// The label in the menus.
    pub fn label(self) -> &'static str {
        match self {
            Self::Open => "Open…",
            Self::SaveAs => "Save As…",
            Self::Quit => "Quit",
            Self::Undo => "Undo",
            Self::Redo => "Redo",
            Self::DeleteRegion => "Delete region",
            Self::ClearRegion => "Clear region",
            Self::SelectSimilarParts => "Select similar parts",
            Self::Cancel => "Cancel",
            Self::FrameShape => "Frame shape",
            Self::SaveScreenshot => "Save screenshot…",
            Self::CommandPalette => "Command palette…",
            Self::KeyboardShortcuts => "Keyboard shortcuts",
        }
    }

    /// What it does, for tooltips.
    pub fn help(self) -> &'static str {
        match self {
            Self::Open => {
                "Open a mesh (OBJ, STL, PLY, OFF, glTF/GLB, 3MF), voxels (binvox), a latent or a session"
            }
            Self::SaveAs => {
                "Save the shape as GLB, glTF, OBJ, STL, PLY or 3MF, its latent, or the session"
            }
            Self::Quit => "Close the editor (asks first when there are unsaved changes)",
            Self::Undo => "Go back one step in the history",
            Self::Redo => "Go forward one step in the history",
            Self::DeleteRegion => "Delete the painted region of the shape (Apply with Delete)",
            Self::ClearRegion => "Unpaint the whole region",
            Self::SelectSimilarParts => {
                "Add to the region the parts alike those it holds (the other legs of a bench)"
            }
            Self::Cancel => "Stop the running job; the document stays as it was",
            Self::FrameShape => "Fit the shape in the viewport",
            Self::SaveScreenshot => "Save the viewport as you see it as a PNG image",
            Self::CommandPalette => "Find and run any command by typing part of its name",
            Self::KeyboardShortcuts => "List every shortcut and viewport gesture",
        }
    }

    /// Its keyboard shortcut, if it has one.
    pub fn shortcut(self) -> Option<egui::KeyboardShortcut> {
        use egui::{Key, KeyboardShortcut, Modifiers};
        let plain = |key| Some(KeyboardShortcut::new(Modifiers::NONE, key));
        match self {
            Self::Open => Some(KeyboardShortcut::new(Modifiers::COMMAND, Key::O)),
            Self::SaveAs => Some(KeyboardShortcut::new(Modifiers::COMMAND, Key::S)),
            Self::Undo => Some(KeyboardShortcut::new(Modifiers::COMMAND, Key::Z)),
            Self::Redo => Some(KeyboardShortcut::new(
                Modifiers::COMMAND.plus(Modifiers::SHIFT),
                Key::Z,
            )),
            Self::DeleteRegion => plain(Key::Delete),
            Self::Cancel => plain(Key::Escape),
            Self::FrameShape => plain(Key::F),
            Self::CommandPalette => Some(KeyboardShortcut::new(
                Modifiers::COMMAND.plus(Modifiers::SHIFT),
                Key::P,
            )),
            Self::KeyboardShortcuts => plain(Key::F1),
            Self::Quit | Self::ClearRegion | Self::SelectSimilarParts | Self::SaveScreenshot => {
                None
            }
        }
    }

    /// Whether the shortcut is a plain key (no modifier): it must not fire while a text
    /// field has the keyboard.
    fn plain_key(self) -> bool {
        self.shortcut()
            .is_some_and(|s| s.modifiers == egui::Modifiers::NONE)
    }
}

impl EditorApp {
    /// Whether `command` can run now.
    pub fn command_enabled(&self, command: Command) -> bool {
        let busy = self.is_busy();
        match command {
            Command::Open
            | Command::SaveAs
            | Command::Quit
            | Command::FrameShape
            | Command::CommandPalette
            | Command::KeyboardShortcuts => true,
            Command::Undo => !busy && self.doc.history.can_undo(),
            Command::Redo => !busy && self.doc.history.can_redo(),
            Command::DeleteRegion => !busy,
            Command::ClearRegion => !self.tools.mask.is_empty(),
            Command::SelectSimilarParts => !busy && !self.tools.mask.is_empty(),
            Command::Cancel => busy,
            Command::SaveScreenshot => self.viewport_rect.is_some() && self.screenshot.is_none(),
        }
    }

    /// Runs `command` if it can run now (the menus, the shortcuts and the buttons call this).
    pub fn run_command(&mut self, command: Command, ctx: &egui::Context) {
        if !self.command_enabled(command) {
            return;
        }
        match command {
            Command::Open => self.open_dialog(ctx),
            Command::SaveAs => self.save_as_dialog(),
            Command::Quit => ctx.send_viewport_cmd(egui::ViewportCommand::Close),
            Command::Undo => self.undo(),
            Command::Redo => self.redo(),
            Command::DeleteRegion => {
                // The region's delete, whatever tool is active: the drag tool's handle is
                // not a region, so it steps aside for the brush.
                self.tools.op = RegionOp::Delete;
                if self.tools.tool == Tool::Drag {
                    self.tools.tool = Tool::Brush;
                }
                self.apply();
            }
            Command::ClearRegion => self.tools.mask.clear(),
            Command::SelectSimilarParts => {
                let added = self.select_similar_parts();
                tracing::info!(added, "selected similar parts");
            }
            Command::Cancel => self.cancel(),
            Command::FrameShape => self.viewport.request_frame(),
            Command::SaveScreenshot => self.screenshot_dialog(ctx),
            Command::CommandPalette => self.palette = Some(palette::Palette::default()),
            Command::KeyboardShortcuts => self.shortcuts_window = true,
        }
    }

    /// A button for `command` (label, shortcut, tooltip, enabled state) that runs it.
    pub(super) fn command_button(&mut self, ui: &mut egui::Ui, command: Command) {
        let mut button = egui::Button::new(command.label());
        if let Some(shortcut) = command.shortcut() {
            button = button.shortcut_text(ui.ctx().format_shortcut(&shortcut));
        }
        let enabled = self.command_enabled(command);
        if ui
            .add_enabled(enabled, button)
            .on_hover_text(command.help())
            .clicked()
        {
            let ctx = ui.ctx().clone();
            self.run_command(command, &ctx);
        }
    }

    /// The keyboard: every command's shortcut. Shortcuts with modifiers are consumed, the
    /// longest modifier set first (so Ctrl+Shift+Z is not taken for Ctrl+Z); plain keys are
    /// read without consuming them (popups still see Esc) and only while no text field has
    /// the keyboard. Esc with no job running drops the gesture in progress.
    pub(super) fn shortcuts(&mut self, ctx: &egui::Context) {
        let typing = ctx.egui_wants_keyboard_input();
        let mut commands: Vec<(Command, egui::KeyboardShortcut)> = Command::ALL
            .into_iter()
            .filter_map(|c| c.shortcut().map(|s| (c, s)))
            .collect();
        let weight = |m: egui::Modifiers| u8::from(m.command) + u8::from(m.shift) + u8::from(m.alt);
        commands.sort_by_key(|(_, s)| std::cmp::Reverse(weight(s.modifiers)));
        let mut pressed = Vec::new();
        ctx.input_mut(|i| {
            for (command, shortcut) in commands {
                let hit = if command.plain_key() {
                    !typing && i.modifiers.is_none() && i.key_pressed(shortcut.logical_key)
                } else {
                    i.consume_shortcut(&shortcut)
                };
                if hit {
                    pressed.push(command);
                }
            }
        });
        for command in pressed {
            if command == Command::Cancel && !self.is_busy() {
                self.gesture = None;
            }
            self.run_command(command, ctx);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_command_is_in_one_menu_and_shortcuts_are_distinct() {
        for command in Command::ALL {
            let menus = MENUS
                .iter()
                .filter(|(_, items)| items.contains(&Some(command)))
                .count();
            assert_eq!(menus, 1, "{command:?} is in {menus} menus");
            assert!(!command.label().is_empty() && !command.help().is_empty());
        }
        let shortcuts: Vec<_> = Command::ALL.iter().filter_map(|c| c.shortcut()).collect();
        for (i, a) in shortcuts.iter().enumerate() {
            assert!(!shortcuts[i + 1..].contains(a), "{a:?} is taken twice");
        }
        assert!(Command::DeleteRegion.plain_key() && !Command::Undo.plain_key());
    }
}
