//! The inference path on fused CPU kernels (`ttt-kernels`): the same block as
//! `tttlrm::Block::forward`, computed on flat f32 buffers with one pass per norm or
//! element-wise chain, strided GEMMs instead of transposed copies, and the LaCT update
//! and apply without intermediate tensors. Used whenever no gradient is tracked (training
//! keeps the candle ops, which autograd can see); the parity tests run through it.
//!
//! Numerics: every reduction sums in a different order than PyTorch and exp/erf are
//! polynomial (see `ttt_kernels::act`), so results differ from the candle path by float32
//! rounding only; both stay within the fixtures' bound.

pub(crate) mod block;
pub(crate) mod lact;

use candle_core::{Result, Storage, StorageRef, Tensor};

/// A tensor's f32 values on the host: borrowed from its storage when contiguous.
pub(crate) enum Host<'a> {
    Borrowed(StorageRef<'a>, usize, usize),
    Owned(Vec<f32>),
}

impl Host<'_> {
    /// The values, row-major.
    pub(crate) fn slice(&self) -> &[f32] {
        match self {
            // `host` only borrows CPU f32 storage, so the empty fallback is never taken.
            Host::Borrowed(guard, start, len) => match &**guard {
                Storage::Cpu(c) => c.as_slice::<f32>().map(|s| &s[*start..*start + *len]).unwrap_or(&[]),
                _ => &[],
            },
            Host::Owned(v) => v,
        }
    }
}

/// Reads a CPU f32 tensor without copying it when it is contiguous.
pub(crate) fn host(t: &Tensor) -> Result<Host<'_>> {
    let (guard, layout) = t.storage_and_layout();
    let fits = matches!(&*guard, Storage::Cpu(c) if c.as_slice::<f32>().is_ok());
    if fits && layout.is_contiguous() {
        let (start, len) = (layout.start_offset(), t.elem_count());
        return Ok(Host::Borrowed(guard, start, len));
    }
    drop(guard);
    Ok(Host::Owned(t.to_dtype(candle_core::DType::F32)?.flatten_all()?.to_vec1()?))
}
