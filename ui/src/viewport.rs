//! The 3D viewport: camera controls and the splat renderer as an egui paint callback.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use egui_wgpu::{CallbackResources, CallbackTrait, ScreenDescriptor};
use ttt_raster::RenderSettings;
use ttt_render::SplatRenderer;
use ttt_scene::{Camera, GaussianSet};

use crate::orbit::OrbitCamera;

/// A scene shared with the renderer; the id tells the renderer when to re-upload.
#[derive(Clone, Debug)]
pub struct SceneHandle {
    pub id: u64,
    pub set: Arc<GaussianSet>,
}

impl SceneHandle {
    /// Wraps a scene with a fresh id.
    pub fn new(set: GaussianSet) -> Self {
        static NEXT: AtomicU64 = AtomicU64::new(1);
        Self { id: NEXT.fetch_add(1, Ordering::Relaxed), set: Arc::new(set) }
    }
}

/// What lives in egui-wgpu's callback resources for the viewport.
struct ViewportResources {
    renderer: SplatRenderer,
    scene_id: u64,
    /// Upload errors (a scene too large for the device), shown by the widget.
    error: Arc<Mutex<Option<String>>>,
}

struct SplatCallback {
    scene: Option<SceneHandle>,
    camera: Camera,
    settings: RenderSettings,
}

impl CallbackTrait for SplatCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _screen: &ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        resources: &mut CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let Some(res) = resources.get_mut::<ViewportResources>() else { return Vec::new() };
        let id = self.scene.as_ref().map_or(0, |s| s.id);
        if res.scene_id != id {
            res.scene_id = id;
            let result = match &self.scene {
                Some(s) => res.renderer.set_scene(device, &s.set).map_err(|e| e.to_string()),
                None => {
                    res.renderer.clear_scene();
                    Ok(())
                }
            };
            if let Ok(mut slot) = res.error.lock() {
                *slot = result.err();
            }
        }
        res.renderer.prepare(device, queue, encoder, &self.camera, &self.settings);
        Vec::new()
    }

    fn paint(
        &self,
        _info: egui::PaintCallbackInfo,
        pass: &mut wgpu::RenderPass<'static>,
        resources: &CallbackResources,
    ) {
        if let Some(res) = resources.get::<ViewportResources>() {
            res.renderer.paint(pass);
        }
    }
}

/// The viewport widget: owns the viewer camera and render settings.
pub struct Viewport {
    pub orbit: OrbitCamera,
    pub settings: RenderSettings,
    gpu: bool,
    error: Arc<Mutex<Option<String>>>,
}

impl Viewport {
    /// Installs the splat renderer into egui-wgpu; without a wgpu render state
    /// the viewport shows a message instead of the scene.
    pub fn install(render_state: Option<&egui_wgpu::RenderState>) -> Self {
        let error = Arc::new(Mutex::new(None));
        // The renderer projects in a compute pass and reads storage buffers in
        // the vertex stage; a GL-only adapter without them gets a message instead.
        let usable = render_state.filter(|rs| {
            let caps = rs.adapter.get_downlevel_capabilities();
            let ok = caps.flags.contains(wgpu::DownlevelFlags::COMPUTE_SHADERS | wgpu::DownlevelFlags::VERTEX_STORAGE) && rs.device.limits().max_storage_buffers_per_shader_stage >= 4;
            if !ok {
                tracing::error!(adapter = %rs.adapter.get_info().name, "the adapter lacks compute shaders or storage buffers");
            }
            ok
        });
        if let Some(rs) = usable {
            let renderer = SplatRenderer::new(&rs.device, Some(rs.target_format));
            rs.renderer.write().callback_resources.insert(ViewportResources {
                renderer,
                scene_id: 0,
                error: error.clone(),
            });
        }
        Self {
            orbit: OrbitCamera::default(),
            settings: RenderSettings { background: [0.08, 0.08, 0.1], sh_degree_cap: 3 },
            gpu: usable.is_some(),
            error,
        }
    }

    /// The renderer's last error, if any (e.g. a scene too large for the GPU).
    pub fn render_error(&self) -> Option<String> {
        self.error.lock().ok().and_then(|e| e.clone())
    }

    /// Draws the scene and handles the camera controls.
    pub fn ui(&mut self, ui: &mut egui::Ui, scene: Option<&SceneHandle>) -> egui::Response {
        let (rect, response) = ui.allocate_exact_size(ui.available_size(), egui::Sense::click_and_drag());
        self.handle_input(ui, &response, rect);
        if !self.gpu {
            ui.painter().text(rect.center(), egui::Align2::CENTER_CENTER, "This graphics adapter has no compute shaders: the viewport cannot draw (install a Vulkan driver, e.g. mesa-vulkan-drivers).", egui::FontId::proportional(16.0), ui.visuals().error_fg_color);
            return response;
        }
        let ppp = ui.ctx().pixels_per_point();
        let (w, h) = ((rect.width() * ppp).round() as u32, (rect.height() * ppp).round() as u32);
        if w > 0 && h > 0 {
            let callback =
                SplatCallback { scene: scene.cloned(), camera: self.orbit.camera(w, h), settings: self.settings };
            ui.painter().add(egui_wgpu::Callback::new_paint_callback(rect, callback));
        }
        response
    }

    fn handle_input(&mut self, ui: &egui::Ui, response: &egui::Response, rect: egui::Rect) {
        let delta = response.drag_delta();
        if response.dragged_by(egui::PointerButton::Primary) {
            self.orbit.orbit(delta.x, delta.y);
        }
        if response.dragged_by(egui::PointerButton::Secondary) || response.dragged_by(egui::PointerButton::Middle) {
            self.orbit.pan(delta.x, delta.y, rect.height());
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.orbit.zoom(scroll);
            }
        }
        if response.double_clicked() {
            self.orbit.reset();
        }
        // WASD fly (Q/E down/up) while the pointer is over the viewport and no text field has focus.
        if response.hovered() && !ui.ctx().egui_wants_keyboard_input() {
            let (fwd, right, up, dt) = ui.input(|i| {
                let axis =
                    |pos: egui::Key, neg: egui::Key| i.key_down(pos) as i32 as f32 - i.key_down(neg) as i32 as f32;
                (
                    axis(egui::Key::W, egui::Key::S),
                    axis(egui::Key::D, egui::Key::A),
                    axis(egui::Key::E, egui::Key::Q),
                    i.stable_dt.min(0.1),
                )
            });
            if fwd != 0.0 || right != 0.0 || up != 0.0 {
                self.orbit.fly(fwd, right, up, dt);
                ui.ctx().request_repaint();
            }
        }
    }
}
