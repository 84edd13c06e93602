//! 3DGS-style adaptive density control during refinement (Kerbl et al. 2023,
//! section 5.2): Gaussians whose projected centre keeps being pulled (mean
//! screen-space gradient above a threshold) are cloned when small (under-
//! reconstruction) and split in two when large (over-reconstruction); nearly
//! transparent and oversized ones are pruned; every so often all opacities are
//! pulled down so that floaters must earn their opacity back.
//!
//! The refine loop keeps its parameters as six tensors (means, log-scales,
//! rotations, opacity logits, SH DC, SH rest) in one `Adam`; these functions
//! edit their rows, new Gaussians starting with zero moments.

use candle_core::{Device, Result, Tensor};

use super::adam::Adam;
use ttt_scene::demo::SplitMix64;
use ttt_scene::gaussians::{logit, normalize_quat, quat_to_matrix, sigmoid};

/// When and how strongly to densify (3DGS's defaults, scaled to a run's length by `for_steps`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DensifyOptions {
    /// First step that densifies.
    pub from: usize,
    /// Last step that densifies (pruning and resets stop too).
    pub until: usize,
    /// Densify every this many steps.
    pub every: usize,
    /// Mean screen-space gradient (NDC units) above which a Gaussian is densified.
    pub grad_threshold: f32,
    /// Largest world scale, as a fraction of the scene extent, that clones instead of splitting.
    pub percent_dense: f32,
    /// Opacity below which a Gaussian is pruned.
    pub min_opacity: f32,
    /// Largest world scale, as a fraction of the scene extent, a Gaussian may keep (after the first reset).
    pub max_scale: f32,
    /// Reset opacities every this many steps (0: never).
    pub reset_every: usize,
    /// Never grow past this many Gaussians (CPU memory and time).
    pub max_gaussians: usize,
}

impl DensifyOptions {
    /// 3DGS's schedule (densify every 100 steps from 500 to 15000 of 30000,
    /// reset opacities every 3000) fitted to a run of `steps` steps: densify
    /// every `steps / 6` (25 to 100) steps over the first half, and reset only
    /// in runs of 3000 steps or more. Short runs cannot afford resets: on the
    /// real capture in `../shared/data` each one dropped the held-out PSNR
    /// to about 5 dB and 200 steps did not win it back (docs/benchmarks.md).
    pub fn for_steps(steps: usize) -> Self {
        let every = (steps / 6).clamp(25, 100);
        Self {
            from: every,
            until: steps / 2,
            every,
            grad_threshold: 2e-4,
            percent_dense: 0.01,
            min_opacity: 0.005,
            max_scale: 0.1,
            reset_every: if steps >= 3000 { steps / 10 } else { 0 },
            max_gaussians: 400_000,
        }
    }

    /// True when `step` (1-based, after the update) is a densification step.
    pub fn densifies_at(&self, step: usize) -> bool {
        step >= self.from && step <= self.until && step.is_multiple_of(self.every.max(1))
    }

    /// True when `step` resets opacities.
    pub fn resets_at(&self, step: usize) -> bool {
        self.reset_every > 0 && step <= self.until && step.is_multiple_of(self.reset_every)
    }
}

/// What one densification did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DensifyReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
    pub after: usize,
}

/// Rows of a `[N, c]` tensor as floats.
fn rows(t: &Tensor) -> Result<(Vec<f32>, usize)> {
    let c = t.dim(1)?;
    Ok((t.flatten_all()?.to_vec1()?, c))
}

/// One densification: clone, split and prune by the mean screen gradients
/// (`sums / counts`), with scales compared against `extent`; `prune_large`
/// also removes Gaussians wider than `max_scale * extent`.
pub fn densify(
    adam: &mut Adam,
    sums: &[f32],
    counts: &[u32],
    extent: f32,
    opts: &DensifyOptions,
    prune_large: bool,
    rng: &mut SplitMix64,
) -> Result<DensifyReport> {
    let n = adam.params[0].var.as_tensor().dim(0)?;
    if sums.len() != n || counts.len() != n {
        candle_core::bail!("densify: statistics for {} Gaussians, the set has {n}", sums.len());
    }
    let (means, _) = rows(adam.params[0].var.as_tensor())?;
    let (log_scales, _) = rows(adam.params[1].var.as_tensor())?;
    let (quats, _) = rows(adam.params[2].var.as_tensor())?;
    let (opac, _) = rows(adam.params[3].var.as_tensor())?;
    let max_scale = |i: usize| log_scales[3 * i..3 * i + 3].iter().fold(f32::MIN, |a, &b| a.max(b)).exp();
    let dense_cut = opts.percent_dense * extent;
    let mut room = opts.max_gaussians.saturating_sub(n);
    let (mut clone, mut split) = (Vec::new(), Vec::new());
    for i in 0..n {
        let grad = if counts[i] > 0 { sums[i] / counts[i] as f32 } else { 0.0 };
        if !(grad >= opts.grad_threshold) || room == 0 {
            continue;
        }
        if max_scale(i) <= dense_cut {
            clone.push(i);
        } else {
            split.push(i);
        }
        room -= 1;
    }
    let too_faint = |i: usize| sigmoid(opac[i]) < opts.min_opacity;
    let too_big = |i: usize| prune_large && max_scale(i) > opts.max_scale * extent;
    // Split parents are replaced by their children; clones keep their parent.
    let mut is_split = vec![false; n];
    for &i in &split {
        is_split[i] = true;
    }
    let mut keep: Vec<u32> =
        (0..n).filter(|&i| !is_split[i] && !too_faint(i) && !too_big(i)).map(|i| i as u32).collect();
    let pruned = n - split.len() - keep.len();
    if keep.is_empty() && clone.is_empty() && split.is_empty() {
        keep.push(0);
    }
    // New rows: clones verbatim, then two children per split parent, sampled
    // from the parent's Gaussian and shrunk by 1 / (0.8 * 2) as 3DGS does.
    let mut new_rows: Vec<Vec<f32>> = Vec::with_capacity(adam.params.len());
    let widths: Vec<usize> = adam.params.iter().map(|p| p.var.as_tensor().dim(1)).collect::<Result<_>>()?;
    let all: Vec<Vec<f32>> =
        adam.params.iter().map(|p| p.var.as_tensor().flatten_all()?.to_vec1()).collect::<Result<_>>()?;
    for (g, w) in widths.iter().enumerate() {
        let mut out = Vec::with_capacity((clone.len() + 2 * split.len()) * w);
        for &i in &clone {
            out.extend_from_slice(&all[g][i * w..(i + 1) * w]);
        }
        new_rows.push(out);
    }
    let shrink = (1.0f32 / 1.6).ln();
    for &i in &split {
        let r = quat_to_matrix(normalize_quat([quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]]));
        let s = [0, 1, 2].map(|k| log_scales[3 * i + k].exp());
        for _ in 0..2 {
            let z = [0, 1, 2].map(|k| s[k] * gaussian(rng));
            for (g, w) in widths.iter().enumerate() {
                let mut row = all[g][i * w..(i + 1) * w].to_vec();
                match g {
                    0 => {
                        for (a, m) in row.iter_mut().enumerate() {
                            *m = means[3 * i + a] + (0..3).map(|b| r[a][b] * z[b]).sum::<f32>();
                        }
                    }
                    1 => row.iter_mut().for_each(|v| *v += shrink),
                    _ => {}
                }
                new_rows[g].extend(row);
            }
        }
    }
    let m = clone.len() + 2 * split.len();
    let new: Vec<Tensor> = new_rows
        .into_iter()
        .zip(&widths)
        .map(|(v, &w)| Tensor::from_vec(v, (m, w), &Device::Cpu))
        .collect::<Result<_>>()?;
    let keep_t = Tensor::new(keep.as_slice(), &Device::Cpu)?;
    adam.keep_and_append(&keep_t, new)?;
    let after = adam.params[0].var.as_tensor().dim(0)?;
    Ok(DensifyReport { cloned: clone.len(), split: split.len(), pruned, after })
}

/// Clamps every opacity to at most `ceiling` (3DGS: 0.01), zeroing its moments.
pub fn reset_opacity(adam: &mut Adam, ceiling: f32) -> Result<()> {
    let t = adam.params[3].var.as_tensor();
    let capped = t.minimum(logit(ceiling) as f64)?;
    adam.reset(3, &capped)
}

/// A standard normal sample (Box-Muller).
fn gaussian(rng: &mut SplitMix64) -> f32 {
    let u1 = rng.uniform().max(1e-7);
    let u2 = rng.uniform();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    /// Parameter `i`'s values.
    fn column(adam: &Adam, i: usize) -> Vec<f32> {
        adam.params[i].var.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
    }

    /// Three Gaussians: small (0.01), large (0.5), faint; width 1 SH DC.
    fn three() -> Adam {
        let dev = Device::Cpu;
        let means = Tensor::from_vec(vec![0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], (3, 3), &dev).unwrap();
        let ls: Vec<f32> = [0.01f32, 0.5, 0.05].iter().flat_map(|s| [s.ln(); 3]).collect();
        let ls = Tensor::from_vec(ls, (3, 3), &dev).unwrap();
        let q = Tensor::from_vec([1.0f32, 0.0, 0.0, 0.0].repeat(3), (3, 4), &dev).unwrap();
        let o = Tensor::from_vec(vec![logit(0.9), logit(0.9), logit(0.001)], (3, 1), &dev).unwrap();
        let dc = Tensor::from_vec(vec![0.1f32, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9], (3, 3), &dev).unwrap();
        let params = [means, ls, q, o, dc].into_iter().map(|t| (Var::from_tensor(&t).unwrap(), 1e-3)).collect();
        Adam::new(params).unwrap()
    }

    #[test]
    fn clones_small_splits_large_and_prunes_faint() {
        let mut adam = three();
        let opts = DensifyOptions { grad_threshold: 1e-3, percent_dense: 0.1, ..DensifyOptions::for_steps(1000) };
        // Gaussians 0 and 1 pulled hard (mean 2e-3 over 2 views), 2 not at all.
        let report =
            densify(&mut adam, &[4e-3, 4e-3, 0.0], &[2, 2, 1], 1.0, &opts, false, &mut SplitMix64::new(3)).unwrap();
        assert_eq!(report, DensifyReport { cloned: 1, split: 1, pruned: 1, after: 4 });
        // Kept: 0 (the clone's parent); new: its clone, then the two children of 1.
        let ls = column(&adam, 1);
        assert!((ls[0].exp() - 0.01).abs() < 1e-6 && (ls[3].exp() - 0.01).abs() < 1e-6);
        for c in [6, 9] {
            assert!((ls[c].exp() - 0.5 / 1.6).abs() < 1e-5, "child scale {}", ls[c].exp());
        }
        let dc = column(&adam, 4);
        assert_eq!(&dc[..6], &[0.1, 0.2, 0.3, 0.1, 0.2, 0.3]);
        assert_eq!(&dc[6..], &[0.4, 0.5, 0.6, 0.4, 0.5, 0.6]);
        // Children lie within a few parent sigmas of the parent's centre.
        let m = column(&adam, 0);
        for c in [6, 9] {
            let d = ((m[c] - 1.0).powi(2) + m[c + 1].powi(2) + m[c + 2].powi(2)).sqrt();
            assert!(d < 2.5, "child {d} from its parent");
        }
        // New rows start with zero moments.
        let (mo, _) = adam.moments(0);
        assert_eq!(mo.dims(), &[4, 3]);
    }

    #[test]
    fn prunes_oversized_after_a_reset_and_respects_the_cap() {
        let mut adam = three();
        let opts = DensifyOptions { max_scale: 0.2, ..DensifyOptions::for_steps(1000) };
        let r = densify(&mut adam, &[0.0; 3], &[1; 3], 1.0, &opts, true, &mut SplitMix64::new(1)).unwrap();
        // The 0.5-wide one is too big, the faint one too faint.
        assert_eq!(r, DensifyReport { cloned: 0, split: 0, pruned: 2, after: 1 });
        let mut adam = three();
        let capped = DensifyOptions { grad_threshold: 1e-3, max_gaussians: 4, ..DensifyOptions::for_steps(1000) };
        let r = densify(&mut adam, &[1.0; 3], &[1; 3], 1.0, &capped, false, &mut SplitMix64::new(1)).unwrap();
        assert_eq!(r.cloned + r.split, 1, "room for one more Gaussian: {r:?}");
    }

    #[test]
    fn reset_caps_opacity() {
        let mut adam = three();
        reset_opacity(&mut adam, 0.01).unwrap();
        let o: Vec<f32> = column(&adam, 3).into_iter().map(sigmoid).collect();
        assert!((o[0] - 0.01).abs() < 1e-5 && (o[1] - 0.01).abs() < 1e-5);
        assert!((o[2] - 0.001).abs() < 1e-6);
    }

    #[test]
    fn schedule_scales_with_the_run() {
        let o = DensifyOptions::for_steps(2000);
        assert_eq!((o.from, o.until, o.every, o.reset_every), (100, 1000, 100, 0));
        assert!(o.densifies_at(100) && !o.densifies_at(110) && o.densifies_at(1000) && !o.densifies_at(1100));
        assert!(!o.resets_at(400));
        let short = DensifyOptions::for_steps(300);
        assert_eq!((short.from, short.until, short.every), (50, 150, 50));
        let long = DensifyOptions::for_steps(30_000);
        assert_eq!((long.from, long.until, long.every, long.reset_every), (100, 15_000, 100, 3000));
        assert!(long.resets_at(3000) && long.resets_at(15_000) && !long.resets_at(18_000));
    }
}
