//! The training path's fused ops: each one candle custom op with a hand-derived backward,
//! in place of a chain of tensor ops whose candle backward costs several fresh buffers and
//! passes per op. Each is tested against the composed ops it replaces, values and
//! gradients. Inference does not use them (it runs `crate::fused`).

pub mod activation;
pub mod gaussian_decode;
pub mod lact;
pub mod linear;
pub mod newton_schulz;
pub mod norm;
pub mod softmax;
pub mod window_attention;

use candle_core::{CpuStorage, DType, Layout, Result, Tensor};
use ttt_kernels::{gemm, Mat, MatMut, Threads};

use crate::fused::{host, Host};

/// Token rows per parallel block of the ops' GEMMs. Fixed, so that partial sums over blocks
/// add up in the same order on any number of cores (the results do not depend on the machine).
pub(crate) const BLOCK_ROWS: usize = 192;

/// `dst = l @ r`, or `dst += l @ r` with `add`, on the calling thread.
pub(crate) fn mm(dst: MatMut<'_>, l: Mat<'_>, r: Mat<'_>, add: bool) {
    gemm(dst, l, r, add.then_some(1.0), 1.0, Threads::One);
}

/// A fresh `rows x cols` product `l @ r`, on the calling thread.
pub(crate) fn product(rows: usize, cols: usize, l: Mat<'_>, r: Mat<'_>) -> Vec<f32> {
    let mut out = vec![0f32; rows * cols];
    mm(MatMut::new(&mut out, rows, cols), l, r, false);
    out
}

/// Element-wise sums of per-block partial results, in block order.
pub(crate) fn sum_into(acc: &mut [f32], part: &[f32]) {
    for (a, b) in acc.iter_mut().zip(part) {
        *a += b;
    }
}

/// The contiguous float32 data of an op's input, or an error naming the op and the input.
pub(crate) fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str, what: &str) -> Result<&'a [f32]> {
    let data = match s {
        CpuStorage::F32(v) => v.as_slice(),
        _ => candle_core::bail!("{op}: {what} must be float32"),
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("{op}: {what} must be contiguous"),
    }
}

/// A backward's float32 tensor on the host, borrowed when contiguous (`fused::host`), or an
/// error naming the op.
pub(crate) fn host_f32<'a>(t: &'a Tensor, op: &str) -> Result<Host<'a>> {
    if t.dtype() != DType::F32 {
        candle_core::bail!("{op} backward: float32 only, got {:?}", t.dtype());
    }
    host(t)
}

/// A backward's gradient for the input `like`: `values` in its shape, on its device.
pub(crate) fn gradient_like(values: Vec<f32>, like: &Tensor) -> Result<Option<Tensor>> {
    Ok(Some(Tensor::from_vec(values, like.shape(), like.device())?))
}

/// The largest absolute value of a tensor (the tests' error measure).
#[cfg(test)]
pub(crate) fn max_abs(t: &candle_core::Tensor) -> f32 {
    t.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}
