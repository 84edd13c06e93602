//! The DPT heads (depth and points), per frame: four aggregator layers,
//! normalised and projected, with a uv sin/cos embedding, brought to four
//! scales (x4, x2, x1, /2), fused coarse to fine by refine blocks, then up to
//! the image size and two convolutions to the output channels, activated:
//! depth `exp` with confidence `1 + exp`; points `sign(x) expm1(|x|)` with
//! confidence `1 + exp`. Every resize is bilinear with `align_corners=True`.

use candle_core::{Device, Result, Tensor, D};
use ttt_model::StateDict;

use crate::config::VggtConfig;
use crate::layers::LayerNorm;

/// A convolution with its padding and stride (and bias, if it has one).
#[derive(Clone, Debug)]
struct Conv {
    w: Tensor,
    b: Option<Tensor>,
    padding: usize,
    stride: usize,
}

impl Conv {
    fn load(
        sd: &StateDict,
        prefix: &str,
        shape: [usize; 4],
        bias: bool,
        padding: usize,
        stride: usize,
    ) -> crate::Result<Self> {
        let w = sd.get(&format!("{prefix}.weight"), &shape)?;
        let b = if bias { Some(sd.get(&format!("{prefix}.bias"), &[shape[0]])?) } else { None };
        Ok(Self { w, b, padding, stride })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.conv2d(&self.w, self.padding, self.stride, 1, 1)?;
        match &self.b {
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }
}

/// How a projected layer is brought to its scale.
#[derive(Clone, Debug)]
enum Resize {
    /// A transposed convolution of kernel and stride `k` (weights `[in, out, k, k]`).
    Up {
        w: Tensor,
        b: Tensor,
        k: usize,
    },
    Same,
    /// A 3x3 stride-2 convolution.
    Down(Conv),
}

/// The residual unit: `conv2(relu(conv1(relu(x)))) + relu(x)` (the reference's
/// ReLU is in place, so the skip adds relu(x), not x).
#[derive(Clone, Debug)]
struct ResidualUnit {
    conv1: Conv,
    conv2: Conv,
}

impl ResidualUnit {
    fn load(sd: &StateDict, prefix: &str, f: usize) -> crate::Result<Self> {
        Ok(Self {
            conv1: Conv::load(sd, &format!("{prefix}.conv1"), [f, f, 3, 3], true, 1, 1)?,
            conv2: Conv::load(sd, &format!("{prefix}.conv2"), [f, f, 3, 3], true, 1, 1)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let r = x.relu()?;
        self.conv2.forward(&self.conv1.forward(&r)?.relu()?)? + r
    }
}

/// A fusion block: `out_conv(up(RCU2(x + RCU1(skip))))`.
#[derive(Clone, Debug)]
struct Refine {
    unit1: Option<ResidualUnit>,
    unit2: ResidualUnit,
    out_conv: Conv,
}

impl Refine {
    fn forward(&self, x: &Tensor, skip: Option<&Tensor>, size: (usize, usize)) -> Result<Tensor> {
        let x = match (skip, &self.unit1) {
            (Some(s), Some(u)) => (x + u.forward(s)?)?,
            _ => x.clone(),
        };
        self.out_conv.forward(&resize_bilinear(&self.unit2.forward(&x)?, size)?)
    }
}

/// What a head's output channels mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DptKind {
    /// Depth and confidence (2 channels).
    Depth,
    /// World points and confidence (4 channels).
    Points,
}

/// One DPT head.
#[derive(Clone, Debug)]
pub struct DptHead {
    kind: DptKind,
    norm: LayerNorm,
    projects: Vec<Conv>,
    resize: Vec<Resize>,
    layer_rn: Vec<Conv>,
    refine: Vec<Refine>,
    output_conv1: Conv,
    output_conv2a: Conv,
    output_conv2b: Conv,
    layers: [usize; 4],
    out_channels: [usize; 4],
    patch_start: usize,
    patch: usize,
}

impl DptHead {
    /// `depth_head.*` or `point_head.*`.
    pub fn load(sd: &StateDict, c: &VggtConfig, kind: DptKind) -> crate::Result<Self> {
        let pre = match kind {
            DptKind::Depth => "depth_head",
            DptKind::Points => "point_head",
        };
        let p = |s: &str| format!("{pre}.{s}");
        let (d, f, oc) = (2 * c.embed_dim, c.dpt.features, c.dpt.out_channels);
        let out_dim = if kind == DptKind::Depth { 2 } else { 4 };
        let projects = (0..4)
            .map(|i| Conv::load(sd, &p(&format!("projects.{i}")), [oc[i], d, 1, 1], true, 0, 1))
            .collect::<crate::Result<_>>()?;
        let up = |i: usize, k: usize| -> crate::Result<Resize> {
            Ok(Resize::Up {
                w: sd.get(&p(&format!("resize_layers.{i}.weight")), &[oc[i], oc[i], k, k])?,
                b: sd.get(&p(&format!("resize_layers.{i}.bias")), &[oc[i]])?,
                k,
            })
        };
        let resize = vec![
            up(0, 4)?,
            up(1, 2)?,
            Resize::Same,
            Resize::Down(Conv::load(sd, &p("resize_layers.3"), [oc[3], oc[3], 3, 3], true, 1, 2)?),
        ];
        let layer_rn = (0..4)
            .map(|i| Conv::load(sd, &p(&format!("scratch.layer{}_rn", i + 1)), [f, oc[i], 3, 3], false, 1, 1))
            .collect::<crate::Result<_>>()?;
        let refine = (1..=4)
            .map(|i| -> crate::Result<Refine> {
                let r = format!("scratch.refinenet{i}");
                Ok(Refine {
                    unit1: if i == 4 {
                        None
                    } else {
                        Some(ResidualUnit::load(sd, &p(&format!("{r}.resConfUnit1")), f)?)
                    },
                    unit2: ResidualUnit::load(sd, &p(&format!("{r}.resConfUnit2")), f)?,
                    out_conv: Conv::load(sd, &p(&format!("{r}.out_conv")), [f, f, 1, 1], true, 0, 1)?,
                })
            })
            .collect::<crate::Result<_>>()?;
        Ok(Self {
            kind,
            norm: LayerNorm::load(sd, &p("norm"), d, 1e-5)?,
            projects,
            resize,
            layer_rn,
            refine,
            output_conv1: Conv::load(sd, &p("scratch.output_conv1"), [f / 2, f, 3, 3], true, 1, 1)?,
            output_conv2a: Conv::load(sd, &p("scratch.output_conv2.0"), [32, f / 2, 3, 3], true, 1, 1)?,
            output_conv2b: Conv::load(sd, &p("scratch.output_conv2.2"), [out_dim, 32, 1, 1], true, 0, 1)?,
            layers: c.dpt.layers,
            out_channels: oc,
            patch_start: c.patch_start(),
            patch: 14,
        })
    }

    /// The head's maps for frames whose aggregator layers are `layers` (`[S, P, 2E]` each) on an
    /// `h x w` patch grid: (values `[S, H, W, C]`, confidence `[S, H, W]`).
    pub fn forward(&self, layers: &[Tensor], grid: (usize, usize)) -> Result<(Tensor, Tensor)> {
        let (h, w) = grid;
        let (img_h, img_w) = (h * self.patch, w * self.patch);
        let mut scaled = Vec::with_capacity(4);
        for i in 0..4 {
            let x = &layers[self.layers[i]];
            let (s, p, d) = x.dims3()?;
            let x = self.norm.forward(&x.narrow(1, self.patch_start, p - self.patch_start)?)?;
            let x = x.transpose(1, 2)?.reshape((s, d, h, w))?;
            let x = self.projects[i].forward(&x)?;
            let uv = (uv_embedding(self.out_channels[i], h, w, img_w, img_h, x.device())? * 0.1)?;
            let x = x.broadcast_add(&uv.unsqueeze(0)?)?;
            let x = match &self.resize[i] {
                Resize::Up { w, b, k } => {
                    x.conv_transpose2d(w, 0, 0, *k, 1)?.broadcast_add(&b.reshape((1, (), 1, 1))?)?
                }
                Resize::Same => x,
                Resize::Down(conv) => conv.forward(&x)?,
            };
            scaled.push(self.layer_rn[i].forward(&x)?);
        }
        let size = |t: &Tensor| -> Result<(usize, usize)> { Ok((t.dim(2)?, t.dim(3)?)) };
        let r4 = self.refine[3].forward(&scaled[3], None, size(&scaled[2])?)?;
        let r3 = self.refine[2].forward(&r4, Some(&scaled[2]), size(&scaled[1])?)?;
        let r2 = self.refine[1].forward(&r3, Some(&scaled[1]), size(&scaled[0])?)?;
        let (h1, w1) = size(&scaled[0])?;
        let r1 = self.refine[0].forward(&r2, Some(&scaled[0]), (2 * h1, 2 * w1))?;
        let out = resize_bilinear(&self.output_conv1.forward(&r1)?, (img_h, img_w))?;
        let c = out.dim(1)?;
        let uv = (uv_embedding(c, img_h, img_w, img_w, img_h, r1.device())? * 0.1)?;
        let out = out.broadcast_add(&uv.unsqueeze(0)?)?;
        let out = self.output_conv2b.forward(&self.output_conv2a.forward(&out)?.relu()?)?;
        let out = out.permute((0, 2, 3, 1))?; // [S, H, W, C]
        let channels = out.dim(D::Minus1)?;
        let values = out.narrow(D::Minus1, 0, channels - 1)?;
        let conf = (out.narrow(D::Minus1, channels - 1, 1)?.squeeze(D::Minus1)?.exp()? + 1.0)?;
        let values = match self.kind {
            DptKind::Depth => values.exp()?,
            // sign(x) (exp|x| - 1)
            DptKind::Points => values.sign()?.mul(&(values.abs()?.exp()? - 1.0)?)?,
        };
        Ok((values, conf))
    }
}

/// `[C, gh, gw]`: sin/cos of u (the first half of the channels) and v on the
/// grid, u and v spanning the image's aspect ratio (computed in f64).
fn uv_embedding(c: usize, gh: usize, gw: usize, img_w: usize, img_h: usize, device: &Device) -> Result<Tensor> {
    let aspect = img_w as f64 / img_h as f64;
    let diag = (aspect * aspect + 1.0).sqrt();
    let (sx, sy) = (aspect / diag, 1.0 / diag);
    let lin = |n: usize, span: f64| -> Vec<f64> {
        let lim = span * (n as f64 - 1.0) / n as f64;
        (0..n).map(|i| if n == 1 { -lim } else { -lim + 2.0 * lim * i as f64 / (n as f64 - 1.0) }).collect()
    };
    let (u, v) = (lin(gw, sx), lin(gh, sy));
    let quarter = c / 4;
    let omega: Vec<f64> = (0..quarter).map(|k| 1.0 / 100f64.powf(k as f64 / quarter as f64)).collect();
    let mut out = vec![0f32; c * gh * gw];
    for y in 0..gh {
        for x in 0..gw {
            for (k, &om) in omega.iter().enumerate() {
                let (a, b) = (u[x] * om, v[y] * om);
                let at = |ch: usize| ch * gh * gw + y * gw + x;
                out[at(k)] = a.sin() as f32;
                out[at(quarter + k)] = a.cos() as f32;
                out[at(2 * quarter + k)] = b.sin() as f32;
                out[at(3 * quarter + k)] = b.cos() as f32;
            }
        }
    }
    Tensor::from_vec(out, (c, gh, gw), device)
}

/// Bilinear resize of `[N, C, H, W]` with `align_corners=True`, as two matrix products.
pub fn resize_bilinear(x: &Tensor, size: (usize, usize)) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let (oh, ow) = size;
    if (oh, ow) == (h, w) {
        return Ok(x.clone());
    }
    let matrix = |out: usize, inp: usize| -> Result<Tensor> {
        let mut m = vec![0f32; out * inp];
        for o in 0..out {
            let src = if out > 1 { o as f64 * (inp as f64 - 1.0) / (out as f64 - 1.0) } else { 0.0 };
            let i0 = (src.floor() as usize).min(inp - 1);
            let i1 = (i0 + 1).min(inp - 1);
            let t = (src - i0 as f64) as f32;
            m[o * inp + i0] += 1.0 - t;
            m[o * inp + i1] += t;
        }
        Tensor::from_vec(m, (out, inp), x.device())
    };
    let (ah, aw) = (matrix(oh, h)?, matrix(ow, w)?);
    let x = x.reshape((n * c, h, w))?;
    let y = ah.broadcast_matmul(&x)?.broadcast_matmul(&aw.t()?)?;
    y.reshape((n, c, oh, ow))
}
