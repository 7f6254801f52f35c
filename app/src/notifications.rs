//! Notifications (toasts): short messages stacked in the viewport's corner that fade after a
//! few seconds; errors stay longer. Every message is also logged.

use std::time::{Duration, Instant};

use eframe::egui;

/// How serious a notification is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// Something finished.
    Info,
    /// Something worked only partly or needs attention.
    Warning,
    /// Something failed; the document is unchanged.
    Error,
}

impl Level {
    fn lifetime(self) -> Duration {
        match self {
            Level::Info => Duration::from_secs(4),
            Level::Warning => Duration::from_secs(8),
            Level::Error => Duration::from_secs(12),
        }
    }
}

/// One message.
#[derive(Clone, Debug)]
pub struct Notification {
    /// Its severity.
    pub level: Level,
    /// The text shown.
    pub text: String,
    shown_at: Instant,
}

/// The messages on show.
#[derive(Default, Debug)]
pub struct Notifications {
    items: Vec<Notification>,
}

/// Notifications shown at once at most (older ones are dropped).
const MAX_SHOWN: usize = 5;

impl Notifications {
    /// Shows `text` at `level` (and logs it).
    pub fn push(&mut self, level: Level, text: impl Into<String>) {
        let text = text.into();
        match level {
            Level::Info => tracing::info!("{text}"),
            Level::Warning => tracing::warn!("{text}"),
            Level::Error => tracing::error!("{text}"),
        }
        self.items.push(Notification {
            level,
            text,
            shown_at: Instant::now(),
        });
        if self.items.len() > MAX_SHOWN {
            self.items.remove(0);
        }
    }

    /// Shorthand for an error notification.
    pub fn error(&mut self, text: impl Into<String>) {
        self.push(Level::Error, text);
    }

    /// Shorthand for an info notification.
    pub fn info(&mut self, text: impl Into<String>) {
        self.push(Level::Info, text);
    }

    /// The messages on show, oldest first.
    pub fn items(&self) -> &[Notification] {
        &self.items
    }

    /// Draws the toasts in the bottom-right corner of `rect`, dropping expired ones; asks for
    /// a repaint while some are on show so they expire on time.
    pub fn notifications_ui(&mut self, ctx: &egui::Context, rect: egui::Rect) {
        let now = Instant::now();
        self.items
            .retain(|n| now.duration_since(n.shown_at) < n.level.lifetime());
        if self.items.is_empty() {
            return;
        }
        ctx.request_repaint_after(Duration::from_millis(250));
        let mut dismissed = None;
        // Long messages wrap: at most 420 points wide, and never wider than the space given.
        let width = (rect.width() - 24.0).clamp(120.0, 420.0);
        egui::Area::new(egui::Id::unique("cns-edit notifications"))
            .order(egui::Order::Foreground)
            .pivot(egui::Align2::RIGHT_BOTTOM)
            .fixed_pos(rect.right_bottom() - egui::vec2(12.0, 12.0))
            .show(ctx, |ui| {
                for (index, n) in self.items.iter().enumerate().rev() {
                    let (fill, icon) = match n.level {
                        Level::Info => (egui::Color32::from_rgb(40, 60, 80), "i"),
                        Level::Warning => (egui::Color32::from_rgb(90, 70, 20), "!"),
                        Level::Error => (egui::Color32::from_rgb(110, 30, 30), "x"),
                    };
                    egui::Frame::popup(ui.style()).fill(fill).show(ui, |ui| {
                        ui.set_max_width(width);
                        ui.horizontal_top(|ui| {
                            ui.label(egui::RichText::new(icon).color(egui::Color32::WHITE));
                            let text = egui::RichText::new(&n.text).color(egui::Color32::WHITE);
                            // Wrap before the dismiss button; a short text keeps its width.
                            ui.scope(|ui| {
                                ui.set_max_width(ui.available_width() - 24.0);
                                ui.add(egui::Label::new(text).wrap());
                            });
                            if ui.small_button("x").on_hover_text("Dismiss").clicked() {
                                dismissed = Some(index);
                            }
                        });
                    });
                }
            });
        if let Some(index) = dismissed {
            self.items.remove(index);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_newest_few() {
        let mut n = Notifications::default();
        for i in 0..(MAX_SHOWN + 2) {
            n.info(format!("m{i}"));
        }
        assert_eq!(n.items().len(), MAX_SHOWN);
        assert_eq!(n.items()[0].text, "m2");
        n.error("bad");
        assert_eq!(n.items().last().map(|m| m.level), Some(Level::Error));
    }
}
