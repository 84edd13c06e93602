//! The iterative camera head: the last layer's camera token per frame,
//! normalised, is refined over `iterations` passes. Each pass embeds the
//! running (un-activated) pose encoding, modulates the token with it
//! (shift, scale, gate from SiLU + linear, on a plain LayerNorm), runs the
//! trunk (frame-causal over the sequence, or one token at a time against the
//! trunk's cache, which gains one entry per pass), and adds the pose branch's
//! delta. Output per pass: translation and quaternion linear, FoV ReLU.

use candle_core::{Device, Result, Tensor, D};
use ttt_model::StateDict;

use crate::aggregator::block_causal_mask;
use crate::config::VggtConfig;
use crate::kv_cache::LayerCache;
use crate::layers::{Block, LayerNorm, Linear};

/// Entries of the pose encoding: translation 3, quaternion 4 (x y z w), FoV 2 (height, width).
pub const POSE_DIM: usize = 9;

/// The camera head's weights.
#[derive(Clone, Debug)]
pub struct CameraHead {
    token_norm: LayerNorm,
    trunk: Vec<Block>,
    trunk_norm: LayerNorm,
    modulation_norm: LayerNorm,
    empty_pose: Tensor,
    embed_pose: Linear,
    modulation: Linear,
    pose_branch: Mlp2,
    iterations: usize,
    dim: usize,
}

/// fc1 -> GELU -> fc2 with different widths (the pose branch: 2E -> E -> 9).
#[derive(Clone, Debug)]
struct Mlp2 {
    fc1: Linear,
    fc2: Linear,
}

impl CameraHead {
    pub fn load(sd: &StateDict, c: &VggtConfig, device: &Device) -> crate::Result<Self> {
        let d = 2 * c.embed_dim;
        let p = |s: &str| format!("camera_head.{s}");
        let trunk = (0..c.camera.trunk_depth)
            .map(|i| Block::load(sd, &p(&format!("trunk.{i}")), d, c.camera.num_heads, c.camera.mlp_ratio, false, 1e-5))
            .collect::<crate::Result<_>>()?;
        Ok(Self {
            token_norm: LayerNorm::load(sd, &p("token_norm"), d, 1e-5)?,
            trunk,
            trunk_norm: LayerNorm::load(sd, &p("trunk_norm"), d, 1e-5)?,
            modulation_norm: LayerNorm::plain(d, 1e-6, device)?,
            empty_pose: sd.get(&p("empty_pose_tokens"), &[1, 1, POSE_DIM])?,
            embed_pose: Linear::load(sd, &p("embed_pose"), POSE_DIM, d, true)?,
            modulation: Linear::load(sd, &p("poseLN_modulation.1"), d, 3 * d, true)?,
            pose_branch: Mlp2 {
                fc1: Linear::load(sd, &p("pose_branch.fc1"), d, d / 2, true)?,
                fc2: Linear::load(sd, &p("pose_branch.fc2"), d / 2, POSE_DIM, true)?,
            },
            iterations: c.camera.iterations,
            dim: d,
        })
    }

    /// Trunk blocks (for caches).
    pub fn trunk_depth(&self) -> usize {
        self.trunk.len()
    }

    /// The token entering the trunk for pass `pose` (None: the first pass).
    fn modulated(&self, t: &Tensor, pose: Option<&Tensor>) -> Result<Tensor> {
        let u = match pose {
            None => {
                self.embed_pose.forward(&self.empty_pose.broadcast_as(t.dims3().map(|(a, b, _)| (a, b, POSE_DIM))?)?)?
            }
            Some(p) => self.embed_pose.forward(p)?,
        };
        let m = self.modulation.forward(&candle_nn::ops::silu(&u)?)?;
        let d = self.dim;
        let (shift, scale, gate) =
            (m.narrow(D::Minus1, 0, d)?, m.narrow(D::Minus1, d, d)?, m.narrow(D::Minus1, 2 * d, d)?);
        let normed = self.modulation_norm.forward(t)?;
        let x = (normed.mul(&(scale + 1.0)?)? + shift)?;
        gate.mul(&x)? + t
    }

    fn delta(&self, x: &Tensor) -> Result<Tensor> {
        let b = &self.pose_branch;
        b.fc2.forward(&b.fc1.forward(&self.trunk_norm.forward(x)?)?.gelu_erf()?)
    }

    /// The refinement passes over normalised tokens `t`, `trunk` running the
    /// trunk on each pass's modulated tokens; the activated pose after each pass.
    fn passes(&self, t: &Tensor, mut trunk: impl FnMut(Tensor) -> Result<Tensor>) -> Result<Vec<Tensor>> {
        let mut pose: Option<Tensor> = None;
        let mut out = Vec::with_capacity(self.iterations);
        for _ in 0..self.iterations {
            let delta = self.delta(&trunk(self.modulated(t, pose.as_ref())?)?)?;
            // The running sum stays un-activated; each pass reports it activated.
            let p = match &pose {
                None => delta,
                Some(p) => (p + delta)?,
            };
            out.push(activate(&p)?);
            pose = Some(p);
        }
        Ok(out)
    }

    /// Every frame's camera tokens `[1, S, 2E]` at once: the activated pose after each pass, `[passes][1, S, 9]`.
    pub fn forward(&self, camera_tokens: &Tensor) -> Result<Vec<Tensor>> {
        let t = self.token_norm.forward(camera_tokens)?;
        let mask = block_causal_mask(t.dim(1)?, 1, t.device())?;
        self.passes(&t, |mut x| {
            for b in &self.trunk {
                x = b.forward(&x, None, Some(&mask))?;
            }
            Ok(x)
        })
    }

    /// One frame's camera token `[1, 1, 2E]` against the trunk's cache (which gains one entry per pass per block).
    pub fn step(&self, camera_token: &Tensor, cache: &mut [LayerCache], frame: usize) -> Result<Vec<Tensor>> {
        let t = self.token_norm.forward(camera_token)?;
        self.passes(&t, |mut x| {
            for (b, layer_cache) in self.trunk.iter().zip(cache.iter_mut()) {
                let (y, new, relevance) = b.forward_cached(&x, None, &layer_cache.pairs())?;
                layer_cache.push_scored(new.k, new.v, frame, &relevance);
                x = y;
            }
            Ok(x)
        })
    }
}

/// Translation and quaternion as they are, FoV through a ReLU.
fn activate(p: &Tensor) -> Result<Tensor> {
    let linear = p.narrow(D::Minus1, 0, 7)?;
    let fov = p.narrow(D::Minus1, 7, 2)?.relu()?;
    Tensor::cat(&[&linear, &fov], D::Minus1)
}
