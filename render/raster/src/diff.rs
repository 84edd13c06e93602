//! The CPU rasterizer as a candle operation with a backward pass, so renders
//! compose with autograd: `render_packed(params, camera, settings, degree)`
//! takes the `[N, 11 + 3K]` packed Gaussians of `crate::packed`
//! and returns the `[H, W, 3]` image over the background; `render_packed_views`
//! renders them from several cameras of one size as one `[V, H, W, 3]` op.

use std::sync::{Arc, Mutex};

use crate::packed::{pack_floats, packed_width, unpack_floats};
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use ttt_scene::Camera;

use crate::RenderSettings;

/// Per-Gaussian sums of the screen-space mean gradient norm (NDC units) and
/// the number of backward passes that saw each Gaussian: what 3DGS densifies by.
#[derive(Debug, Default)]
pub struct ScreenGradients {
    stats: Mutex<(Vec<f32>, Vec<u32>)>,
}

impl ScreenGradients {
    /// Zeroed statistics for `n` Gaussians.
    pub fn new(n: usize) -> Self {
        Self { stats: Mutex::new((vec![0.0; n], vec![0; n])) }
    }

    /// The sums and counts so far.
    pub fn snapshot(&self) -> (Vec<f32>, Vec<u32>) {
        self.stats.lock().map(|s| s.clone()).unwrap_or_else(|e| e.into_inner().clone())
    }

    fn add(&self, screen: &[Option<f32>]) {
        let mut guard = self.stats.lock().unwrap_or_else(|e| e.into_inner());
        let (sum, count) = &mut *guard;
        if sum.len() != screen.len() {
            // The set changed size without new statistics: start them over.
            *sum = vec![0.0; screen.len()];
            *count = vec![0; screen.len()];
        }
        for (i, g) in screen.iter().enumerate() {
            if let Some(g) = g {
                sum[i] += g;
                count[i] += 1;
            }
        }
    }
}

/// The rasterizer of one camera as a candle op.
pub struct RasterizeOp {
    pub camera: Camera,
    pub settings: RenderSettings,
    pub sh_degree: u32,
    /// Where the backward adds the screen-space gradients, when densifying.
    pub screen: Option<Arc<ScreenGradients>>,
    /// The forward's Gaussians (unpacked), projection and compositing, for the backward.
    record: Mutex<Option<(ttt_scene::GaussianSet, crate::cpu::ForwardRecord)>>,
}

impl RasterizeOp {
    /// The op for one camera (`screen`: where the backward adds screen-space gradients).
    pub fn new(camera: Camera, settings: RenderSettings, sh_degree: u32, screen: Option<Arc<ScreenGradients>>) -> Self {
        Self { camera, settings, sh_degree, screen, record: Mutex::new(None) }
    }

    fn scene(&self, data: &[f32]) -> ttt_scene::GaussianSet {
        unpack_floats(data, self.sh_degree)
    }
}

fn floats(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

impl CustomOp1 for RasterizeOp {
    fn name(&self) -> &'static str {
        "gaussian-rasterize"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let data = packed_floats(storage, layout, self.sh_degree)?;
        let set = self.scene(data);
        let (img, record) = crate::cpu::render_recorded(&set, &self.camera, &self.settings);
        // Kept for `bwd` (candle calls it on this op, with this input); freed there, or with the graph.
        *self.record.lock().unwrap_or_else(|e| e.into_inner()) = Some((set, record));
        let out: Vec<f32> = img.rgb.into_iter().flatten().collect();
        Ok((CpuStorage::F32(out), Shape::from((self.camera.height as usize, self.camera.width as usize, 3))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let d_rgb: Vec<[f32; 3]> = floats(grad_res)?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let record = self.record.lock().unwrap_or_else(|e| e.into_inner()).take();
        let (grads, screen) = match record {
            Some((set, r)) => r.gradients_and_screen(&set, &d_rgb),
            None => {
                let set = self.scene(&floats(arg)?);
                crate::cpu::backward::gradients_and_screen(&set, &self.camera, &self.settings, &d_rgb)
            }
        };
        if let Some(acc) = &self.screen {
            acc.add(&screen);
        }
        Ok(Some(Tensor::from_vec(pack_floats(&grads), arg.dims(), arg.device())?))
    }
}

/// The rasterizer of several cameras of one size as one candle op: the set is unpacked
/// once, the projection's camera-independent work is shared, and the backward sums the
/// views' gradients into one `[N, 11 + 3K]` tensor.
pub struct RasterizeViewsOp {
    /// The views, all of one image size.
    pub cameras: Vec<Camera>,
    /// Background and SH cap, shared by the views.
    pub settings: RenderSettings,
    /// SH degree of the packed layout.
    pub sh_degree: u32,
    /// The forward's Gaussians (unpacked) and every view's record, for the backward.
    record: Mutex<Option<(ttt_scene::GaussianSet, Vec<crate::cpu::ForwardRecord>)>>,
}

impl RasterizeViewsOp {
    /// The op for `cameras`, which must share one image size.
    pub fn new(cameras: Vec<Camera>, settings: RenderSettings, sh_degree: u32) -> Self {
        Self { cameras, settings, sh_degree, record: Mutex::new(None) }
    }

    fn size(&self) -> Result<(usize, usize)> {
        let Some(first) = self.cameras.first() else { candle_core::bail!("rasterize-views needs a camera") };
        let (w, h) = (first.width, first.height);
        if w == 0 || h == 0 {
            candle_core::bail!("rasterize-views needs a camera with pixels, got {w}x{h}");
        }
        if let Some(c) = self.cameras.iter().find(|c| (c.width, c.height) != (w, h)) {
            candle_core::bail!("rasterize-views cameras must share one size: {w}x{h} and {}x{}", c.width, c.height);
        }
        Ok((h as usize, w as usize))
    }
}

impl CustomOp1 for RasterizeViewsOp {
    fn name(&self) -> &'static str {
        "gaussian-rasterize-views"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (h, w) = self.size()?;
        let set = unpack_floats(packed_floats(storage, layout, self.sh_degree)?, self.sh_degree);
        let rendered = crate::cpu::render_recorded_views(&set, &self.cameras, &self.settings);
        let mut out = Vec::with_capacity(self.cameras.len() * h * w * 3);
        let mut records = Vec::with_capacity(rendered.len());
        for (img, record) in rendered {
            out.extend(img.rgb.into_iter().flatten());
            records.push(record);
        }
        // Kept for `bwd` (candle calls it on this op, with this input); freed there, or with the graph.
        *self.record.lock().unwrap_or_else(|e| e.into_inner()) = Some((set, records));
        Ok((CpuStorage::F32(out), Shape::from((self.cameras.len(), h, w, 3))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let (h, w) = self.size()?;
        let d_rgb: Vec<[f32; 3]> = floats(grad_res)?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let per_view: Vec<&[[f32; 3]]> = d_rgb.chunks_exact(h * w).collect();
        let record = self.record.lock().unwrap_or_else(|e| e.into_inner()).take();
        let (set, records) = match record {
            Some(r) => r,
            None => {
                // The forward's record was taken (a second backward): render again.
                let set = unpack_floats(&floats(arg)?, self.sh_degree);
                let records = crate::cpu::render_recorded_views(&set, &self.cameras, &self.settings)
                    .into_iter()
                    .map(|(_, r)| r)
                    .collect();
                (set, records)
            }
        };
        let grads = crate::cpu::gradients_views(&set, &records, &per_view);
        Ok(Some(Tensor::from_vec(pack_floats(&grads), arg.dims(), arg.device())?))
    }
}

/// The contiguous float32 `[N, 11 + 3K]` rows of an op's input.
fn packed_floats<'a>(storage: &'a CpuStorage, layout: &Layout, sh_degree: u32) -> Result<&'a [f32]> {
    let width = packed_width(sh_degree);
    let dims = layout.shape().dims();
    if dims.len() != 2 || dims[1] != width {
        candle_core::bail!("rasterize expects [N, {width}] packed Gaussians, got {dims:?}");
    }
    let data = match storage {
        CpuStorage::F32(v) => v,
        _ => candle_core::bail!("rasterize expects float32 parameters"),
    };
    match layout.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("rasterize expects contiguous parameters"),
    }
}

/// A rasterizer that renders packed parameters (`train::packed` layout) to a
/// `[H, W, 3]` image and propagates gradients back to them.
pub trait DifferentiableRenderer: Sync {
    fn render(&self, packed: &Tensor, camera: &Camera, sh_degree: u32) -> Result<Tensor>;

    /// `render` from every camera of `cameras`, one `[H, W, 3]` image each.
    fn render_views(&self, packed: &Tensor, cameras: &[Camera], sh_degree: u32) -> Result<Vec<Tensor>> {
        cameras.iter().map(|c| self.render(packed, c, sh_degree)).collect()
    }

    /// `render` with SH evaluated to at most `degree_cap`; the backward adds
    /// each Gaussian's screen-space mean gradient to `screen` when given.
    fn render_tracked(
        &self,
        packed: &Tensor,
        camera: &Camera,
        sh_degree: u32,
        degree_cap: u32,
        screen: Option<Arc<ScreenGradients>>,
    ) -> Result<Tensor>;
}

/// Renders packed Gaussians `[N, 11 + 3K]` to `[H, W, 3]`, differentiably.
pub fn render_packed(params: &Tensor, camera: &Camera, settings: &RenderSettings, sh_degree: u32) -> Result<Tensor> {
    params.contiguous()?.apply_op1(RasterizeOp::new(*camera, *settings, sh_degree, None))
}

/// Renders packed Gaussians `[N, 11 + 3K]` from cameras of one size to `[V, H, W, 3]`, differentiably.
pub fn render_packed_views(
    params: &Tensor,
    cameras: &[Camera],
    settings: &RenderSettings,
    sh_degree: u32,
) -> Result<Tensor> {
    params.contiguous()?.apply_op1(RasterizeViewsOp::new(cameras.to_vec(), *settings, sh_degree))
}

/// The CPU rasterizer for `ttt_train::refine`.
pub struct CpuDiffRenderer {
    pub settings: RenderSettings,
}

impl DifferentiableRenderer for CpuDiffRenderer {
    fn render(&self, packed: &Tensor, camera: &Camera, sh_degree: u32) -> Result<Tensor> {
        render_packed(packed, camera, &self.settings, sh_degree)
    }

    /// One op for all the views when they share a size, one per view otherwise.
    fn render_views(&self, packed: &Tensor, cameras: &[Camera], sh_degree: u32) -> Result<Vec<Tensor>> {
        let one_size = cameras.windows(2).all(|p| (p[0].width, p[0].height) == (p[1].width, p[1].height));
        let empty = cameras.first().is_some_and(|c| c.width == 0 || c.height == 0);
        if cameras.len() < 2 || !one_size || empty {
            return cameras.iter().map(|c| self.render(packed, c, sh_degree)).collect();
        }
        let images = render_packed_views(packed, cameras, &self.settings, sh_degree)?;
        (0..cameras.len()).map(|v| images.get(v)).collect()
    }

    fn render_tracked(
        &self,
        packed: &Tensor,
        camera: &Camera,
        sh_degree: u32,
        degree_cap: u32,
        screen: Option<Arc<ScreenGradients>>,
    ) -> Result<Tensor> {
        let settings = RenderSettings { sh_degree_cap: degree_cap.min(self.settings.sh_degree_cap), ..self.settings };
        packed.contiguous()?.apply_op1(RasterizeOp::new(*camera, settings, sh_degree, screen))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn op_matches_the_rasterizer_and_autograd_reaches_every_group() {
        let set = ttt_scene::demo::demo_scene(200);
        let cam = Camera::look_at(40, 30, 0.9, glam::Vec3::new(0.0, -0.5, -3.5), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
        let settings = RenderSettings::WHITE;
        let packed = crate::packed::pack(&set, &Device::Cpu).unwrap();
        // Split into groups and concatenate, as refinement does: gradients must reach each part.
        let parts: Vec<Var> = [(0, 3), (3, 6), (6, 10), (10, 11), (11, packed.dim(1).unwrap())]
            .iter()
            .map(|&(a, b)| Var::from_tensor(&packed.narrow(1, a, b - a).unwrap().contiguous().unwrap()).unwrap())
            .collect();
        let cat = Tensor::cat(&parts.iter().map(|v| v.as_tensor()).collect::<Vec<_>>(), 1).unwrap();
        let img = render_packed(&cat, &cam, &settings, set.sh_degree).unwrap();
        let direct = crate::cpu::render(&set, &cam, &settings);
        let ours: Vec<f32> = img.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(ours, direct.rgb.iter().flatten().copied().collect::<Vec<_>>());
        let grads = img.sqr().unwrap().mean_all().unwrap().backward().unwrap();
        for (i, v) in parts.iter().enumerate() {
            let g = grads.get(v).unwrap_or_else(|| panic!("group {i} got no gradient"));
            let max = g.abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(max > 0.0, "group {i} has an all-zero gradient");
        }
    }

    #[test]
    fn the_views_op_is_the_per_view_ops_forward_and_backward() {
        let set = ttt_scene::demo::demo_scene(300);
        let at =
            |x: f32| Camera::look_at(40, 30, 0.9, glam::Vec3::new(x, -0.5, -3.5), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
        let cameras = [at(0.0), at(1.2), at(-0.9)];
        let settings = RenderSettings::WHITE;
        let var = Var::from_tensor(&crate::packed::pack(&set, &Device::Cpu).unwrap()).unwrap();
        let renderer = CpuDiffRenderer { settings };
        let together = renderer.render_views(var.as_tensor(), &cameras, set.sh_degree).unwrap();
        let apart: Vec<Tensor> =
            cameras.iter().map(|c| render_packed(var.as_tensor(), c, &settings, set.sh_degree).unwrap()).collect();
        let weights: Vec<Tensor> = (0..3)
            .map(|k| Tensor::rand(0f32, 1.0, (30, 40, 3), &Device::Cpu).unwrap() * (k + 1) as f64)
            .map(|t| t.unwrap())
            .collect();
        let loss = |images: &[Tensor]| -> Tensor {
            let terms: Vec<Tensor> =
                images.iter().zip(&weights).map(|(i, w)| (i * w).unwrap().sum_all().unwrap()).collect();
            Tensor::stack(&terms, 0).unwrap().sum_all().unwrap()
        };
        for (a, b) in together.iter().zip(&apart) {
            assert_eq!(
                a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                b.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            );
        }
        let g_together =
            loss(&together).backward().unwrap().get(&var).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let g_apart =
            loss(&apart).backward().unwrap().get(&var).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let scale = g_apart.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 0.0);
        for (j, (a, b)) in g_together.iter().zip(&g_apart).enumerate() {
            assert!((a - b).abs() <= 1e-5 * scale, "parameter {j}: {a} against {b}");
        }
        // Cameras of different sizes fall back to one op each.
        let small = Camera::look_at(20, 16, 0.9, glam::Vec3::new(0.0, -0.5, -3.5), glam::Vec3::ZERO, glam::Vec3::NEG_Y);
        let mixed = renderer.render_views(var.as_tensor(), &[cameras[0], small], set.sh_degree).unwrap();
        assert_eq!(mixed[1].dims(), &[16, 20, 3]);
        assert!(render_packed_views(var.as_tensor(), &[cameras[0], small], &settings, set.sh_degree).is_err());
        // An image without pixels is an error for the views op; render_views goes per view.
        let none = Camera { width: 0, height: 0, ..cameras[0] };
        assert!(render_packed_views(var.as_tensor(), &[none, none], &settings, set.sh_degree).is_err());
        assert!(renderer.render_views(var.as_tensor(), &[none, none], set.sh_degree).is_ok());
    }
}
