//! SiLU and GELU (exact erf) as one differentiable op each.
//!
//! candle's backward of these is op by op: SiLU's is 8 tensor ops (neg, exp, +1, recip,
//! ...), GELU's 14, each a fresh buffer the size of the activation, and the training
//! graph holds four activations per block. This op runs the forward with
//! `ttt_kernels::act` and the backward in one pass: `dy * f'(x)`, with
//! `silu'(x) = s (1 + x (1 - s))`, `s = sigmoid(x)`, and `gelu'(x) = Phi(x) + x phi(x)`.
//! exp and erf are the kernels' polynomials (4e-7 relative, 5e-7 absolute).

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};

use super::{contiguous_f32, gradient_like, host_f32};

/// Which activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// `x * sigmoid(x)`.
    Silu,
    /// `0.5 x (1 + erf(x / sqrt 2))`.
    GeluErf,
}

impl Activation {
    /// The activation of `x` (float32), differentiable.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1(self)
    }
}

impl CustomOp1 for Activation {
    fn name(&self) -> &'static str {
        match self {
            Activation::Silu => "silu",
            Activation::GeluErf => "gelu-erf",
        }
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, self.name(), "x")?;
        let mut y = x.to_vec();
        match self {
            Activation::Silu => ttt_kernels::act::silu(&mut y),
            Activation::GeluErf => ttt_kernels::act::gelu_erf(&mut y),
        }
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let x = host_f32(arg, self.name())?;
        let mut dy = host_f32(grad_res, self.name())?.slice().to_vec();
        match self {
            Activation::Silu => ttt_kernels::act::silu_backward(x.slice(), &mut dy),
            Activation::GeluErf => ttt_kernels::act::gelu_erf_backward(x.slice(), &mut dy),
        }
        gradient_like(dy, arg)
    }
}

#[cfg(test)]
mod tests {
    use super::super::max_abs;
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn values_and_gradients_match_candles_ops() {
        let dev = Device::Cpu;
        // More elements than one kernel chunk (2^14), and a last chunk that is not full.
        let x0 = (Tensor::randn(0f32, 1.0, (7, 3000), &dev).unwrap() * 3.0).unwrap();
        let probe = Tensor::randn(0f32, 1.0, (7, 3000), &dev).unwrap();
        for act in [Activation::Silu, Activation::GeluErf] {
            let x = Var::from_tensor(&x0).unwrap();
            let fused = act.apply(x.as_tensor()).unwrap();
            let plain = match act {
                Activation::Silu => x.as_tensor().silu().unwrap(),
                Activation::GeluErf => x.as_tensor().gelu_erf().unwrap(),
            };
            let diff = max_abs(&(&fused - &plain).unwrap());
            assert!(diff < 1e-5, "{act:?} forward: {diff}");
            let gf = (&fused * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            let gp = (&plain * &probe).unwrap().sum_all().unwrap().backward().unwrap();
            let (a, b) = (gf.get(x.as_tensor()).unwrap(), gp.get(x.as_tensor()).unwrap());
            let diff = max_abs(&(a - b).unwrap());
            // candle's GELU backward rounds 1/sqrt(2 pi) to 0.398942 (4e-7 relative).
            assert!(diff < 1e-5 * max_abs(b), "{act:?} gradient: {diff}");
        }
    }

    #[test]
    fn other_dtypes_are_errors() {
        let x = Tensor::zeros(4, DType::F64, &Device::Cpu).unwrap();
        assert!(Activation::Silu.apply(&x).is_err());
    }
}
