//! Adam with one learning rate per parameter tensor, and row selection so
//! pruning Gaussians keeps the moments of the survivors.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// One optimised tensor with its learning rate and Adam moments.
pub struct AdamParam {
    pub var: Var,
    pub lr: f64,
    m: Tensor,
    v: Tensor,
}

/// Adam (Kingma & Ba) with bias correction, beta1 0.9, beta2 0.999, eps 1e-15 (as 3DGS).
pub struct Adam {
    pub params: Vec<AdamParam>,
    step: usize,
    /// Decoupled weight decay (AdamW); 0 for plain Adam.
    pub weight_decay: f64,
}

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-15;

impl Adam {
    /// An optimiser over `(tensor, learning rate)` pairs.
    pub fn new(params: Vec<(Var, f64)>) -> Result<Self> {
        let params = params
            .into_iter()
            .map(|(var, lr)| {
                let m = var.zeros_like()?;
                let v = var.zeros_like()?;
                Ok(AdamParam { var, lr, m, v })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { params, step: 0, weight_decay: 0.0 })
    }

    /// Steps taken so far.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// The moments of parameter `i` (for checkpoints).
    pub fn moments(&self, i: usize) -> (&Tensor, &Tensor) {
        (&self.params[i].m, &self.params[i].v)
    }

    /// Restores moments and the step count from a checkpoint.
    pub fn restore(&mut self, step: usize, moments: Vec<(Tensor, Tensor)>) -> Result<()> {
        if moments.len() != self.params.len() {
            candle_core::bail!("checkpoint has {} optimiser entries, the model {}", moments.len(), self.params.len());
        }
        for (p, (m, v)) in self.params.iter_mut().zip(moments) {
            if m.dims() != p.var.dims() || v.dims() != p.var.dims() {
                candle_core::bail!("optimiser state shape {:?} does not match {:?}", m.dims(), p.var.dims());
            }
            p.m = m;
            p.v = v;
        }
        self.step = step;
        Ok(())
    }

    /// One update from the gradients of a backward pass (missing gradients
    /// leave a tensor unchanged). One fused pass over each tensor's floats:
    /// a dozen tensor operations per step cost more than the update itself.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_scaled(grads, 1.0, 1.0)
    }

    /// One update with every learning rate times `lr_scale` and every gradient
    /// times `grad_scale` (for schedules and clipping).
    pub fn step_scaled(&mut self, grads: &GradStore, lr_scale: f64, grad_scale: f64) -> Result<()> {
        self.step += 1;
        let wd = self.weight_decay;
        let bc1 = 1.0 - BETA1.powi(self.step as i32);
        let bc2 = 1.0 - BETA2.powi(self.step as i32);
        for p in &mut self.params {
            let Some(g) = grads.get(&p.var) else { continue };
            let shape = p.var.as_tensor().shape().clone();
            let device = p.var.as_tensor().device().clone();
            let mut x: Vec<f32> = p.var.as_tensor().flatten_all()?.to_vec1()?;
            let g: Vec<f32> = g.flatten_all()?.to_vec1()?;
            let mut m: Vec<f32> = p.m.flatten_all()?.to_vec1()?;
            let mut v: Vec<f32> = p.v.flatten_all()?.to_vec1()?;
            let (b1, b2, lr) = (BETA1 as f32, BETA2 as f32, (p.lr * lr_scale) as f32);
            let (gs, decay) = (grad_scale as f32, (1.0 - p.lr * lr_scale * wd) as f32);
            let (c1, c2) = (bc1 as f32, bc2 as f32);
            for i in 0..x.len() {
                let gi = g[i] * gs;
                m[i] = b1 * m[i] + (1.0 - b1) * gi;
                v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                x[i] = x[i] * decay - lr * (m[i] / c1) / ((v[i] / c2).sqrt() + EPS as f32);
            }
            p.var.set(&Tensor::from_vec(x, shape.clone(), &device)?)?;
            p.m = Tensor::from_vec(m, shape.clone(), &device)?;
            p.v = Tensor::from_vec(v, shape, &device)?;
        }
        Ok(())
    }

    /// The global L2 norm of the gradients of all parameters.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut sum = 0.0f64;
        for p in &self.params {
            if let Some(g) = grads.get(&p.var) {
                sum += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        Ok(sum.sqrt())
    }

    /// Keeps rows `keep` of every tensor and its moments, then appends `new`
    /// (one `[m, ...]` tensor per parameter, m rows each) with zero moments.
    pub fn keep_and_append(&mut self, keep: &Tensor, new: Vec<Tensor>) -> Result<()> {
        if new.len() != self.params.len() {
            candle_core::bail!("{} new row tensors for {} parameters", new.len(), self.params.len());
        }
        for (p, rows) in self.params.iter_mut().zip(new) {
            let zeros = rows.zeros_like()?;
            p.var = Var::from_tensor(&Tensor::cat(&[&p.var.as_tensor().index_select(keep, 0)?, &rows], 0)?)?;
            p.m = Tensor::cat(&[&p.m.index_select(keep, 0)?, &zeros], 0)?;
            p.v = Tensor::cat(&[&p.v.index_select(keep, 0)?, &zeros], 0)?;
        }
        Ok(())
    }

    /// Replaces parameter `i`'s values and zeroes its moments (3DGS's opacity reset).
    pub fn reset(&mut self, i: usize, values: &Tensor) -> Result<()> {
        let p = &mut self.params[i];
        if values.dims() != p.var.dims() {
            candle_core::bail!("reset with shape {:?} for a parameter of shape {:?}", values.dims(), p.var.dims());
        }
        p.var = Var::from_tensor(values)?;
        p.m = values.zeros_like()?;
        p.v = values.zeros_like()?;
        Ok(())
    }

    /// Keeps rows `keep` (dimension 0) of every tensor and its moments.
    pub fn select_rows(&mut self, keep: &Tensor) -> Result<()> {
        for p in &mut self.params {
            let kept = p.var.as_tensor().index_select(keep, 0)?;
            p.var = Var::from_tensor(&kept)?;
            p.m = p.m.index_select(keep, 0)?;
            p.v = p.v.index_select(keep, 0)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn minimises_a_quadratic_and_prunes_rows() {
        let x = Var::from_vec(vec![3.0f32, -2.0, 5.0, 1.0], (4, 1), &Device::Cpu).unwrap();
        let mut adam = Adam::new(vec![(x, 0.1)]).unwrap();
        for _ in 0..400 {
            let loss = adam.params[0].var.as_tensor().sqr().unwrap().sum_all().unwrap();
            adam.step(&loss.backward().unwrap()).unwrap();
        }
        let v: Vec<f32> = adam.params[0].var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
        assert!(v.iter().all(|x| x.abs() < 0.05), "{v:?}");
        let keep = Tensor::new(&[0u32, 2], &Device::Cpu).unwrap();
        adam.select_rows(&keep).unwrap();
        assert_eq!(adam.params[0].var.as_tensor().dims(), &[2, 1]);
    }
}
