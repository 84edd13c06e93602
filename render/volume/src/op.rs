//! The volume renderer as a candle op: the packed field (`TriplaneField::packed`,
//! 1-D) in, the `[H, W, 3]` image out, its backward [`crate::backward`].

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use ttt_scene::camera::Camera;
use ttt_scene::triplane::TriplaneField;

use crate::VolumeSettings;

/// One camera's render of a field given as its packed vector.
pub struct RenderFieldOp {
    pub camera: Camera,
    pub settings: VolumeSettings,
    pub resolution: usize,
    pub channels: usize,
    pub hidden: usize,
    pub extent: f32,
    /// The field's contracted shell (`TriplaneField::shell`; 0: none).
    pub shell: f32,
    /// Render only these pixels (row-major indices; output `[n, 3]`); the whole image when `None`.
    pub pixels: Option<std::sync::Arc<Vec<u32>>>,
}

impl RenderFieldOp {
    fn field(&self, packed: &[f32]) -> Result<TriplaneField> {
        let want = TriplaneField::packed_len(self.resolution, self.channels, self.hidden);
        if packed.len() != want {
            candle_core::bail!(
                "a {0}x{0}x{1} triplane with {2} hidden units packs {want} values, got {3}",
                self.resolution,
                self.channels,
                self.hidden,
                packed.len()
            );
        }
        Ok(TriplaneField::from_packed(packed, self.resolution, self.channels, self.hidden, self.extent)
            .with_shell(self.shell))
    }
}

impl CustomOp1 for RenderFieldOp {
    fn name(&self) -> &'static str {
        "triplane-volume-render"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let data = match storage {
            CpuStorage::F32(v) => v,
            _ => candle_core::bail!("the volume renderer expects float32 parameters"),
        };
        let Some((a, b)) = layout.contiguous_offsets() else {
            candle_core::bail!("the volume renderer expects contiguous parameters")
        };
        let field = self.field(&data[a..b])?;
        if let Some(pixels) = &self.pixels {
            let rgb: Vec<f32> =
                crate::render_pixels(&field, &self.camera, &self.settings, pixels).into_iter().flatten().collect();
            return Ok((CpuStorage::F32(rgb), Shape::from((pixels.len(), 3))));
        }
        let rgb: Vec<f32> = crate::render(&field, &self.camera, &self.settings).into_iter().flatten().collect();
        Ok((CpuStorage::F32(rgb), Shape::from((self.camera.height as usize, self.camera.width as usize, 3))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let field = self.field(&arg.flatten_all()?.to_vec1::<f32>()?)?;
        let d: Vec<[f32; 3]> =
            grad_res.flatten_all()?.to_vec1::<f32>()?.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let grads = match &self.pixels {
            Some(pixels) => crate::backward_pixels(&field, &self.camera, &self.settings, pixels, &d),
            None => crate::backward(&field, &self.camera, &self.settings, &d),
        };
        Ok(Some(Tensor::from_vec(grads, arg.dims(), arg.device())?))
    }
}

/// Renders a packed field `[P]` to `[H, W, 3]`, differentiably.
pub fn render_packed(packed: &Tensor, op: RenderFieldOp) -> Result<Tensor> {
    packed.flatten_all()?.contiguous()?.apply_op1(op)
}
