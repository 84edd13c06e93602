//! Per-view exposure compensation for refinement: an affine colour per input
//! view, `render * (1 + gain_v) + bias_v` (one gain and bias per channel),
//! learnt beside the Gaussians. Phone and camera captures change exposure and
//! white balance between photos; without it the scene explains those changes
//! with view-dependent colour and floaters. Gains and biases are centred over
//! the views before use, so the views' mean exposure is the identity: the
//! refined scene shows the capture's average exposure, and held-out views are
//! rendered without any compensation.

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Result, Tensor, Var};

use super::adam::Adam;

/// The learnt gains and biases of every input view, with their optimiser.
pub struct ViewExposure {
    /// `[V, 3]` gains (0: unchanged).
    gain: Var,
    /// `[V, 3]` biases.
    bias: Var,
    adam: Adam,
}

impl ViewExposure {
    /// Identity exposures for `views` views, learnt at rate `lr`.
    pub fn new(views: usize, lr: f64) -> Result<Self> {
        let gain = Var::zeros((views.max(1), 3), DType::F32, &Device::Cpu)?;
        let bias = Var::zeros((views.max(1), 3), DType::F32, &Device::Cpu)?;
        let adam = Adam::new(vec![(gain.clone(), lr), (bias.clone(), lr)])?;
        Ok(Self { gain, bias, adam })
    }

    /// The centred `(gain, bias)` of `view`, each `[3]`.
    pub fn affine(&self, view: usize) -> Result<(Tensor, Tensor)> {
        let centred = |v: &Var| -> Result<Tensor> {
            let t = v.as_tensor();
            t.broadcast_sub(&t.mean_keepdim(0)?)?.get(view)
        };
        Ok((centred(&self.gain)?, centred(&self.bias)?))
    }

    /// The centred gain and bias of `view` as `[gain r, g, b, bias r, g, b]`.
    pub fn values(&self, view: usize) -> Result<[f32; 6]> {
        let (g, b) = self.affine(view)?;
        let v: Vec<f32> = Tensor::cat(&[g, b], 0)?.to_vec1()?;
        Ok(std::array::from_fn(|i| v[i]))
    }

    /// `image` (`[H, W, 3]`) as input view `view` saw it.
    pub fn apply(&self, image: &Tensor, view: usize) -> Result<Tensor> {
        let (gain, bias) = self.affine(view)?;
        image.broadcast_mul(&(gain + 1.0)?)?.broadcast_add(&bias)
    }

    /// One Adam step on the gains and biases from a backward pass through `apply`.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.adam.step(grads)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_as_the_identity_and_learns_a_views_exposure_with_the_mean_held() {
        let dev = Device::Cpu;
        let image = Tensor::from_vec(vec![0.2f32, 0.4, 0.6, 0.5, 0.5, 0.5], (1, 2, 3), &dev).unwrap();
        let mut exposure = ViewExposure::new(2, 0.01).unwrap();
        let same = exposure.apply(&image, 1).unwrap();
        assert_eq!(
            same.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            image.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        // View 0 was photographed 20% brighter: fitting it raises its gain, lowers view 1's by as much.
        let target = (&image * 1.2).unwrap();
        for _ in 0..300 {
            let seen = exposure.apply(&image, 0).unwrap();
            let loss = (seen - &target).unwrap().sqr().unwrap().mean_all().unwrap();
            exposure.step(&loss.backward().unwrap()).unwrap();
        }
        let fitted = exposure.apply(&image, 0).unwrap();
        let err = (fitted - &target).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(err < 0.01, "view 0 fits its brighter photo to {err}");
        let (g0, b0) = exposure.affine(0).unwrap();
        let (g1, b1) = exposure.affine(1).unwrap();
        let sum = |a: Tensor, b: Tensor| (a + b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(sum(g0, g1) < 1e-6 && sum(b0, b1) < 1e-6, "the centred exposures average to the identity");
    }
}
