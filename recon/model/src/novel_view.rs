//! The direct novel-view head of TTT-LVSM, the pretraining task tttLRM starts
//! from: a target view enters the backbone as tokens of its rays alone (the
//! Plücker channels of the posed input, RGB zero), apply-only like a virtual
//! view, and a linear head turns each output token into its patch of RGB.
//! No rasterizer is involved, so a training step is cheap, and the same fast
//! weights that the Gaussian decoder reads can be asked for any camera.
//!
//! Our key names (the official release has no such head): `novel_view.0.weight`
//! (LayerNorm `[d]`) and `novel_view.1.weight` (Linear `[3 p p, d]`, no bias);
//! the patch is laid out (row, col, channel) as the tokenizer reads it.

use candle_core::{Device, Result, Tensor};

use super::layers::{layer_norm, linear, sigmoid};
use super::rays::{posed_input, ViewCamera};
use super::weights::{StateDict, WeightsError};

const LN_EPS: f64 = 1e-5;

/// Name of the head's LayerNorm weight; its presence marks a model that has the head.
pub const NORM_KEY: &str = "novel_view.0.weight";
/// Name of the head's projection weight.
pub const PROJ_KEY: &str = "novel_view.1.weight";

/// The error of a pass that asks a model without the head for novel views.
pub(crate) fn missing_head() -> candle_core::Error {
    candle_core::Error::Msg(format!("this model has no novel-view head (its weights lack {NORM_KEY})"))
}

/// LayerNorm, Linear to a patch of RGB, sigmoid.
#[derive(Clone, Debug)]
pub struct NovelViewHead {
    pub ln: Tensor,
    pub proj: Tensor,
    pub patch: usize,
}

impl NovelViewHead {
    /// The head from `sd` when it has one (shapes checked), `None` when it has none.
    pub fn from_state_dict(sd: &StateDict, d: usize, patch: usize) -> std::result::Result<Option<Self>, WeightsError> {
        if !sd.tensors().contains_key(NORM_KEY) && !sd.tensors().contains_key(PROJ_KEY) {
            return Ok(None);
        }
        Ok(Some(Self { ln: sd.get(NORM_KEY, &[d])?, proj: sd.get(PROJ_KEY, &[3 * patch * patch, d])?, patch }))
    }

    /// Target-view tokens `[u*N, d]` (patch-major per view) to images `[u, H, W, 3]` in [0, 1].
    pub fn decode(&self, tokens: &Tensor, views: usize, height: usize, width: usize) -> Result<Tensor> {
        let p = self.patch;
        let out = sigmoid(&linear(&layer_norm(tokens, &self.ln, LN_EPS)?, &self.proj)?)?;
        // [u, H/p, W/p, p, p, 3] -> [u, H/p, p, W/p, p, 3]
        out.reshape((views, height / p, width / p, p, p, 3))?
            .permute((0, 1, 3, 2, 4, 5))?
            .reshape((views, height, width, 3))
    }
}

/// The posed input `[12, H, W]` of a target view: its rays, no colour (the
/// RGB channels 0, which is what grey 0.5 maps to).
pub fn ray_input(cam: &ViewCamera, height: usize, width: usize, device: &Device) -> Result<Tensor> {
    posed_input(cam, &vec![0.5; 3 * height * width], height, width, device)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> ViewCamera {
        let mut c2w = [[0.0f32; 4]; 4];
        for (i, row) in c2w.iter_mut().enumerate() {
            row[i] = 1.0;
        }
        c2w[0][3] = 0.3;
        c2w[2][3] = -2.0;
        ViewCamera { fxfycxcy: [20.0, 21.0, 8.0, 4.0], c2w }
    }

    #[test]
    fn ray_input_is_the_posed_input_without_colour() {
        let (h, w) = (8, 16);
        // rgb 0.5 maps to 0 in the posed input.
        let grey = vec![0.5f32; 3 * h * w];
        let posed = posed_input(&cam(), &grey, h, w, &Device::Cpu).unwrap();
        let rays = ray_input(&cam(), h, w, &Device::Cpu).unwrap();
        let diff = (posed - rays).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0);
    }

    #[test]
    fn decode_lays_patches_out_row_col_channel() {
        // An identity projection: each pixel must read channel ((row % p) p + col % p) 3 + c
        // of its patch's token.
        let (p, h, w) = (2, 2, 4);
        let d = 3 * p * p;
        let n = (h / p) * (w / p);
        let mut eye = vec![0.0f32; d * d];
        for i in 0..d {
            eye[i * d + i] = 1.0;
        }
        let head = NovelViewHead {
            ln: Tensor::ones(d, candle_core::DType::F32, &Device::Cpu).unwrap(),
            proj: Tensor::from_vec(eye, (d, d), &Device::Cpu).unwrap(),
            patch: p,
        };
        let data: Vec<f32> = (0..n * d).map(|i| ((i * 7919) % 23) as f32 / 23.0 - 0.5).collect();
        let tokens = Tensor::from_vec(data, (n, d), &Device::Cpu).unwrap();
        let img = head.decode(&tokens, 1, h, w).unwrap();
        let flat = sigmoid(&layer_norm(&tokens, &head.ln, LN_EPS).unwrap()).unwrap();
        let flat: Vec<Vec<f32>> = flat.to_vec2().unwrap();
        let img: Vec<Vec<Vec<f32>>> = img.squeeze(0).unwrap().to_vec3().unwrap();
        for row in 0..h {
            for col in 0..w {
                let token = (row / p) * (w / p) + col / p;
                for ch in 0..3 {
                    let k = ((row % p) * p + col % p) * 3 + ch;
                    assert_eq!(img[row][col][ch], flat[token][k], "pixel ({row}, {col}) channel {ch}");
                }
            }
        }
    }
}
