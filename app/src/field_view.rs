//! The triplane decoder in the viewport. A field (read from the stream's fast
//! weights, or opened from a `.triplane` file) is volume-rendered on a render
//! thread of its own, so a long render never holds up the stream worker or
//! the UI:
//!
//! - while the camera moves: a preview at a fraction of each side and half the
//!   samples, stretched over the viewport; the fraction adapts so a preview
//!   takes about 30-100 ms (a quarter of each side to start: about 50 ms for an
//!   object at 1280x720 on two cores, see docs/benchmarks.md; a field that is
//!   fog everywhere skips nothing and gets coarser previews);
//! - once the camera has stopped: the viewport's full size, 64 samples (and
//!   32 in the shell of a field that has one), in bands of rows, abandoned as soon as the camera moves again.
//!
//! Both use the CPU renderer's viewport settings: empty space skipped by the
//! field's occupancy and rays stopped below 1e-3 transmittance (within one
//! 8-bit step of the exact render; `ttt_volume::occupancy` says why). On a CPU
//! this beats the wgpu field renderer on lavapipe by far (docs/benchmarks.md),
//! so the viewport draws with it everywhere.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::Instant;

use ttt_scene::triplane::PlacedField;
use ttt_scene::Camera;
use ttt_volume::{Occupancy, VolumeSettings};

use crate::worker::WorkerMsg;

/// The preview renders `1 / divisor` of each side: 4 to start, adapted within these bounds.
const PREVIEW_DIVISOR: u32 = 4;
const PREVIEW_DIVISOR_RANGE: (u32, u32) = (2, 16);
/// A preview slower than this gets coarser, one faster than a third of it finer.
const PREVIEW_SECONDS: f64 = 0.1;
/// Rows a full render does between looks at whether it is still wanted.
const BAND_ROWS: u32 = 24;

/// A field to show, with the generation that tags its renders.
struct FieldScene {
    generation: u64,
    placed: PlacedField,
}

/// One render asked of the render thread.
struct FieldRequest {
    id: u64,
    scene: Arc<FieldScene>,
    camera: Camera,
    full: bool,
    /// The preview's divisor of each side.
    divisor: u32,
}

/// A finished render, tagged with its request and field generation.
#[derive(Debug)]
pub struct FieldImage {
    pub id: u64,
    pub generation: u64,
    /// The viewport camera it was rendered for (original frame, viewport size).
    pub camera: Camera,
    /// Full size (false: the moving-camera preview).
    pub full: bool,
    pub width: u32,
    pub height: u32,
    /// Row-major RGB in [0, 1].
    pub rgb: Vec<[f32; 3]>,
    pub seconds: f64,
}

/// The field on screen and its render requests.
pub struct FieldView {
    scene: Option<Arc<FieldScene>>,
    /// What the field is (shown in the viewport's caption).
    pub label: String,
    thread: Option<(Sender<FieldRequest>, Arc<AtomicU64>)>,
    next_id: u64,
    /// The render on its way: request id, camera, full size, field generation.
    pending: Option<(u64, Camera, bool, u64)>,
    shown: Option<Shown>,
    /// The preview's divisor of each side, adapted to how long previews take.
    divisor: u32,
}

impl Default for FieldView {
    fn default() -> Self {
        Self {
            scene: None,
            label: String::new(),
            thread: None,
            next_id: 0,
            pending: None,
            shown: None,
            divisor: PREVIEW_DIVISOR,
        }
    }
}

struct Shown {
    generation: u64,
    camera: Camera,
    full: bool,
    texture: egui::TextureHandle,
    size: [u32; 2],
    seconds: f64,
}

impl FieldView {
    /// Shows `field` from now on (a new readout or a file), described by `label`.
    pub fn set_field(&mut self, field: PlacedField, label: String) {
        let generation = self.scene.as_ref().map_or(1, |s| s.generation + 1);
        self.scene = Some(Arc::new(FieldScene { generation, placed: field }));
        self.label = label;
    }

    /// No field any more (the stream closed or restarted).
    pub fn clear(&mut self) {
        self.scene = None;
        self.shown = None;
        self.pending = None;
        self.label.clear();
    }

    /// The field on screen, if any.
    pub fn field(&self) -> Option<&PlacedField> {
        self.scene.as_ref().map(|s| &s.placed)
    }

    /// Whether the render on screen is full size (`None`: nothing rendered yet).
    pub fn shown_full(&self) -> Option<bool> {
        self.shown.as_ref().map(|s| s.full)
    }

    /// True while a render is on its way (the UI keeps polling).
    pub fn is_rendering(&self) -> bool {
        self.pending.is_some()
    }

    /// Asks for the render `camera` needs now, if any: a preview when it differs from what
    /// is shown (or the field changed), the full size once a preview of it is shown.
    pub fn request(&mut self, camera: Camera, tx: &Sender<WorkerMsg>) {
        let Some(scene) = self.scene.clone() else { return };
        let current = |c: &Camera, g: u64| *c == camera && g == scene.generation;
        let full = match (&self.pending, &self.shown) {
            // A render of this very view of this field is on its way.
            (Some((_, c, _, g)), _) if current(c, *g) => return,
            // A preview is quick: wait for it; a full render is abandoned for the new view.
            (Some((_, _, false, _)), _) => return,
            (_, Some(s)) if current(&s.camera, s.generation) => {
                if s.full {
                    return;
                }
                true
            }
            _ => false,
        };
        self.next_id += 1;
        let id = self.next_id;
        let (sender, latest) = self.thread.get_or_insert_with(|| spawn_renderer(tx.clone()));
        latest.store(id, Ordering::Relaxed);
        let generation = scene.generation;
        if sender.send(FieldRequest { id, scene, camera, full, divisor: self.divisor }).is_ok() {
            self.pending = Some((id, camera, full, generation));
        }
    }

    /// A render came back: shown when it is of the current field.
    pub fn receive(&mut self, ctx: &egui::Context, image: FieldImage) {
        if self.pending.is_some_and(|(id, ..)| id == image.id) {
            self.pending = None;
        }
        if self.scene.as_ref().is_none_or(|s| s.generation != image.generation) {
            return;
        }
        if !image.full {
            let (lo, hi) = PREVIEW_DIVISOR_RANGE;
            if image.seconds > PREVIEW_SECONDS {
                self.divisor = (self.divisor * 2).min(hi);
            } else if image.seconds < PREVIEW_SECONDS / 3.0 {
                self.divisor = (self.divisor / 2).max(lo);
            }
        }
        let bytes: Vec<u8> = image.rgb.iter().flat_map(|c| c.map(ttt_scene::metrics::unit_to_u8)).collect();
        let color = egui::ColorImage::from_rgb([image.width as usize, image.height as usize], &bytes);
        let texture = ctx.load_texture("triplane-view", color, egui::TextureOptions::LINEAR);
        self.shown = Some(Shown {
            generation: image.generation,
            camera: image.camera,
            full: image.full,
            texture,
            size: [image.width, image.height],
            seconds: image.seconds,
        });
    }

    /// Draws the latest render over `rect` (it was rendered for the viewport's aspect).
    pub fn paint(&self, painter: &egui::Painter, rect: egui::Rect, hide_timings: bool) {
        painter.rect_filled(rect, 0.0, egui::Color32::WHITE);
        let Some(s) = &self.shown else {
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "Rendering the triplane field...",
                egui::FontId::proportional(18.0),
                egui::Color32::DARK_GRAY,
            );
            return;
        };
        let uv = egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0));
        painter.image(s.texture.id(), rect, uv, egui::Color32::WHITE);
        let quality = if s.full { "full size" } else { "preview while the camera moves" };
        let time = if hide_timings { String::new() } else { format!(", {:.0} ms", s.seconds * 1e3) };
        painter.text(
            rect.left_bottom() + egui::vec2(8.0, -8.0),
            egui::Align2::LEFT_BOTTOM,
            format!("Triplane field ({}): {}x{}, {quality}{time}", self.label, s.size[0], s.size[1]),
            egui::FontId::proportional(13.0),
            egui::Color32::DARK_GRAY,
        );
    }
}

/// Starts the render thread; the counter holds the newest request's id.
fn spawn_renderer(tx: Sender<WorkerMsg>) -> (Sender<FieldRequest>, Arc<AtomicU64>) {
    let (req_tx, req_rx) = channel::<FieldRequest>();
    let latest = Arc::new(AtomicU64::new(0));
    let newest = latest.clone();
    ttt_process::spawn_worker("triplane-view", move || render_loop(&req_rx, &newest, &tx));
    (req_tx, latest)
}

fn render_loop(rx: &Receiver<FieldRequest>, latest: &AtomicU64, tx: &Sender<WorkerMsg>) {
    // The occupancy of the field last rendered, by generation.
    let mut occupancy: Option<(u64, Occupancy)> = None;
    while let Ok(mut req) = rx.recv() {
        // Only the newest request counts.
        while let Ok(newer) = rx.try_recv() {
            req = newer;
        }
        let start = Instant::now();
        let field = &req.scene.placed.field;
        if occupancy.as_ref().is_none_or(|(g, _)| *g != req.scene.generation) {
            occupancy = Some((req.scene.generation, Occupancy::of(field, Occupancy::VIEWPORT_SIGMA)));
        }
        let occ = occupancy.as_ref().map(|(_, o)| o);
        let (w, h) = if req.full {
            (req.camera.width, req.camera.height)
        } else {
            ((req.camera.width / req.divisor).max(1), (req.camera.height / req.divisor).max(1))
        };
        let camera = req.scene.placed.camera_in_field(&req.camera.resized(w, h));
        let settings = if req.full {
            VolumeSettings::VIEWPORT
        } else {
            VolumeSettings {
                samples: VolumeSettings::VIEWPORT.samples / 2,
                shell_samples: VolumeSettings::VIEWPORT.shell_samples / 2,
                ..VolumeSettings::VIEWPORT
            }
        };
        let Some(rgb) = render_bands(field, &camera, &settings, occ, || latest.load(Ordering::Relaxed) != req.id)
        else {
            // Abandoned for a newer view; its reply clears `pending` on the UI side.
            let image = FieldImage {
                id: req.id,
                generation: 0,
                camera: req.camera,
                full: req.full,
                width: 0,
                height: 0,
                rgb: Vec::new(),
                seconds: 0.0,
            };
            let _ = tx.send(WorkerMsg::FieldView(image));
            continue;
        };
        let image = FieldImage {
            id: req.id,
            generation: req.scene.generation,
            camera: req.camera,
            full: req.full,
            width: w,
            height: h,
            rgb,
            seconds: start.elapsed().as_secs_f64(),
        };
        if tx.send(WorkerMsg::FieldView(image)).is_err() {
            return;
        }
    }
}

/// Renders `camera`'s image in bands of rows, giving up (`None`) when `stale` says so.
fn render_bands(
    field: &ttt_scene::triplane::TriplaneField,
    camera: &Camera,
    settings: &VolumeSettings,
    occupancy: Option<&Occupancy>,
    stale: impl Fn() -> bool,
) -> Option<Vec<[f32; 3]>> {
    let mut rgb = Vec::with_capacity((camera.width * camera.height) as usize);
    let mut row = 0;
    while row < camera.height {
        if stale() {
            return None;
        }
        let rows = BAND_ROWS.min(camera.height - row);
        rgb.extend(ttt_volume::render_viewport(field, &camera.rows(row, rows), settings, occupancy));
        row += rows;
    }
    Some(rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn placed() -> PlacedField {
        PlacedField {
            field: ttt_scene::triplane::TriplaneField::sphere(16, 4, 8, 0.5, 1),
            frame: glam::DMat4::IDENTITY,
            scale: 1.0,
        }
    }

    fn cam(x: f32) -> Camera {
        Camera::look_at(48, 32, 0.9, glam::Vec3::new(x, 0.2, -3.0), glam::Vec3::ZERO, glam::Vec3::NEG_Y)
    }

    fn wait(rx: &Receiver<WorkerMsg>) -> FieldImage {
        match rx.recv_timeout(std::time::Duration::from_secs(30)) {
            Ok(WorkerMsg::FieldView(image)) => image,
            other => panic!("expected a field render, got {other:?}"),
        }
    }

    /// A moved camera gets a preview first, then (still) the full size; nothing more while
    /// it stays; a new field starts over; the bands put together are the whole render.
    #[test]
    fn previews_while_moving_then_the_full_size_when_still() {
        let ctx = egui::Context::default();
        let (tx, rx) = channel();
        let mut view = FieldView::default();
        view.request(cam(0.0), &tx);
        assert!(!view.is_rendering(), "no field, nothing to render");
        view.set_field(placed(), "test".into());
        view.request(cam(0.0), &tx);
        let preview = wait(&rx);
        assert!(!preview.full && preview.width == 12 && preview.height == 8);
        view.receive(&ctx, preview);
        view.request(cam(0.0), &tx);
        let full = wait(&rx);
        assert!(full.full && full.width == 48 && full.height == 32);
        let p = placed();
        let whole = ttt_volume::render_viewport(
            &p.field,
            &p.camera_in_field(&cam(0.0)),
            &VolumeSettings::VIEWPORT,
            Some(&Occupancy::of(&p.field, Occupancy::VIEWPORT_SIGMA)),
        );
        let worst = full
            .rgb
            .iter()
            .zip(&whole)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0f32, f32::max);
        assert!(full.rgb.len() == whole.len() && worst < 1e-4, "the bands make the whole image: {worst}");
        view.receive(&ctx, full);
        view.request(cam(0.0), &tx);
        assert!(!view.is_rendering(), "the full render of this view is on screen");
        view.request(cam(0.5), &tx);
        let moved = wait(&rx);
        assert!(!moved.full, "moved: a preview again");
        view.receive(&ctx, moved);
        view.set_field(placed(), "newer".into());
        view.request(cam(0.5), &tx);
        assert!(!wait(&rx).full, "a new field starts with a preview");
    }

    /// Slow previews get coarser and quick ones finer, within the bounds.
    #[test]
    fn the_preview_size_follows_how_long_previews_take() {
        let ctx = egui::Context::default();
        let mut view = FieldView::default();
        view.set_field(placed(), "test".into());
        let image = |seconds: f64| FieldImage {
            id: 0,
            generation: 1,
            camera: cam(0.0),
            full: false,
            width: 1,
            height: 1,
            rgb: vec![[1.0; 3]],
            seconds,
        };
        assert_eq!(view.divisor, 4);
        view.receive(&ctx, image(0.5));
        assert_eq!(view.divisor, 8);
        for _ in 0..4 {
            view.receive(&ctx, image(0.5));
        }
        assert_eq!(view.divisor, 16, "at most a sixteenth of each side");
        view.receive(&ctx, image(0.05));
        assert_eq!(view.divisor, 16, "between the bounds: kept");
        for _ in 0..5 {
            view.receive(&ctx, image(0.001));
        }
        assert_eq!(view.divisor, 2);
    }
}
