//! Terminal progress bars (indicatif) for long headless work; hidden when not on a terminal.

use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar over a fraction in [0, 1], labelled by the current stage.
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar titled `title`; it only draws when stderr is a terminal.
    pub fn new(title: &str) -> Self {
        let bar = ProgressBar::new(1000);
        let style =
            ProgressStyle::with_template("{prefix:>8} [{bar:30}] {percent:>3}% {msg} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
        bar.set_style(style);
        bar.set_prefix(title.to_owned());
        Self { bar }
    }

    /// Sets the stage label and the fraction done.
    pub fn set(&self, stage: &str, fraction: f32) {
        self.bar.set_message(stage.to_owned());
        self.bar
            .set_position((fraction.clamp(0.0, 1.0) * 1000.0) as u64);
    }

    /// Completes and clears the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
