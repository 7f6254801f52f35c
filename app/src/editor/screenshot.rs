//! View > Save screenshot: the viewport as the user sees it (shape, region overlay, markers,
//! previews) written as a PNG. egui captures the next rendered frame
//! (`ViewportCommand::Screenshot`); the callback crops it to the viewport's rectangle and
//! writes the file atomically, and the outcome comes back to the UI as a notification.

use std::sync::mpsc;

use image::RgbaImage;

use super::*;

/// A screenshot on its way: where it goes and the channel its outcome arrives on.
pub struct PendingScreenshot {
    path: PathBuf,
    done: mpsc::Receiver<std::result::Result<(u32, u32), String>>,
}

/// The part of `image` (a frame of the whole window, `pixels_per_point` pixels per point)
/// under `rect` (points), clamped to the image.
pub fn crop(image: &egui::ColorImage, rect: egui::Rect, pixels_per_point: f32) -> RgbaImage {
    let [w, h] = image.size;
    let to_px = |v: f32, max: usize| ((v * pixels_per_point).round().max(0.0) as usize).min(max);
    let (x0, x1) = (to_px(rect.min.x, w), to_px(rect.max.x, w));
    let (y0, y1) = (to_px(rect.min.y, h), to_px(rect.max.y, h));
    let mut out = RgbaImage::new((x1 - x0) as u32, (y1 - y0) as u32);
    for (y, row) in (y0..y1).enumerate() {
        for (x, col) in (x0..x1).enumerate() {
            let c = image.pixels[row * w + col];
            out.put_pixel(x as u32, y as u32, image::Rgba(c.to_srgba_unmultiplied()));
        }
    }
    out
}

impl EditorApp {
    /// Asks for a screenshot of the viewport to be written to `path` (PNG; an existing file is
    /// replaced: the dialog has asked). The file is written when the next frame has been
    /// rendered; [`Self::screenshot_pending`] says whether it still is on its way.
    pub fn save_screenshot(&mut self, path: PathBuf, ctx: &egui::Context) {
        let Some(rect) = self.viewport_rect else {
            self.notifications
                .error("There is no viewport to take a screenshot of.");
            return;
        };
        let (tx, rx) = mpsc::channel();
        let target = path.clone();
        let repaint = ctx.clone();
        let callback = egui::ScreenshotCallback::new(move |image: Arc<egui::ColorImage>| {
            let ppp = image.size[0] as f32 / repaint.content_rect().width().max(1.0);
            let cropped = crop(&image, rect, ppp);
            let size = cropped.dimensions();
            let outcome = crate::cli::render::save_png(&cropped, &target, true)
                .map(|()| size)
                .map_err(|e| format!("{e:#}"));
            let _ = tx.send(outcome);
            repaint.request_repaint();
        });
        ctx.send_viewport_cmd(egui::ViewportCommand::Screenshot(callback));
        self.screenshot = Some(PendingScreenshot { path, done: rx });
        ctx.request_repaint();
    }

    /// Whether a screenshot is still being taken.
    pub fn screenshot_pending(&self) -> bool {
        self.screenshot.is_some()
    }

    /// The dialog, then [`Self::save_screenshot`].
    pub(super) fn screenshot_dialog(&mut self, ctx: &egui::Context) {
        let name = format!("{}.png", self.doc.export_stem());
        if let Some(path) = files::screenshot_dialog(&name, self.settings.last_folder.as_deref()) {
            self.settings.remember_folder(&path);
            self.save_screenshot(path, ctx);
        }
    }

    /// Reports a finished screenshot.
    pub(super) fn poll_screenshot(&mut self) {
        let Some(pending) = &self.screenshot else {
            return;
        };
        let outcome = match pending.done.try_recv() {
            Ok(outcome) => outcome,
            Err(mpsc::TryRecvError::Empty) => return,
            Err(mpsc::TryRecvError::Disconnected) => {
                Err("the window did not deliver the frame".to_owned())
            }
        };
        let path = pending.path.clone();
        self.screenshot = None;
        match outcome {
            Ok((w, h)) => self.notifications.info(format!(
                "Saved a {w} x {h} screenshot to {}",
                path.display()
            )),
            Err(e) => self.notifications.error(format!("Screenshot failed: {e}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_takes_the_rect_in_pixels_and_clamps() {
        let mut image = egui::ColorImage::filled([8, 6], egui::Color32::BLACK);
        image.pixels[8 + 2] = egui::Color32::from_rgb(200, 10, 20);
        // Points at 2 pixels per point: (1, 0.5)-(3, 2.5) is pixels (2, 1)-(6, 5).
        let rect = egui::Rect::from_min_max(egui::pos2(1.0, 0.5), egui::pos2(3.0, 2.5));
        let out = crop(&image, rect, 2.0);
        assert_eq!(out.dimensions(), (4, 4));
        assert_eq!(out.get_pixel(0, 0).0, [200, 10, 20, 255]);
        assert_eq!(out.get_pixel(1, 1).0, [0, 0, 0, 255]);
        let past = egui::Rect::from_min_max(egui::pos2(2.0, 1.0), egui::pos2(99.0, 99.0));
        assert_eq!(crop(&image, past, 2.0).dimensions(), (4, 4));
    }
}
