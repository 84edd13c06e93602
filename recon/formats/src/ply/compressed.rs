//! PlayCanvas's compressed PLY (SuperSplat, splat-transform), written from its
//! published layout: a `chunk` element (one per 256 splats: float min/max of
//! x y z, of the log-scales and, in the newer layout, of the colours), a
//! `vertex` element of four uint words per splat, and an optional `sh`
//! element of uchar `f_rest_*`.
//!
//! Words: position and scale 11-10-11 bits (x in the top 11) of the value's
//! place between the chunk's min and max; colour 8-8-8-8 (r g b in the top
//! three bytes as places between the chunk's colour min and max, or raw in
//! [0, 1] in the older 12-float layout; opacity after the sigmoid in the low
//! byte); rotation 2-10-10-10, the index of the largest component of the
//! (w, x, y, z) quaternion in the top 2 bits and each other component as
//! `c / sqrt 2 + 0.5` in 10 bits. SH bytes: `trunc((c / 8 + 0.5) x 256)`.
//! Values stay in the PLY's frame.
//!
//! Quantisation (per value, at most): positions 0.5/2047 (x, z) or 0.5/1023
//! (y) of the chunk's extent; log-scales the same of their range (clamped to
//! [-20, 20]); colours 0.5/255 of their range; opacity 0.5/255; quaternion
//! components 0.5/1023 x sqrt 2; SH 8/256 (truncation). Writing sorts the
//! splats along a Morton curve so chunks are compact, as the reference does.

use rayon::prelude::*;

use super::header::{Encoding, Header, PlyElement};
use super::PlyProblem;
use ttt_scene::gaussians::{logit, normalize_quat, sigmoid, GaussianSet};
use ttt_scene::sh::{sh_coeff_count, sh_degree_for_coeffs};

/// Splats per chunk.
pub const CHUNK: usize = 256;
const SH_C0: f32 = 0.282_094_8;
const CHUNK_PROPS: [&str; 18] = [
    "min_x",
    "min_y",
    "min_z",
    "max_x",
    "max_y",
    "max_z",
    "min_scale_x",
    "min_scale_y",
    "min_scale_z",
    "max_scale_x",
    "max_scale_y",
    "max_scale_z",
    "min_r",
    "min_g",
    "min_b",
    "max_r",
    "max_g",
    "max_b",
];
const VERTEX_PROPS: [&str; 4] = ["packed_position", "packed_rotation", "packed_scale", "packed_color"];

/// Whether `header` is the compressed layout (a `chunk` element and packed vertices).
pub fn is_compressed(header: &Header) -> bool {
    let vertex = header.elements.iter().find(|e| e.name == "vertex");
    header.elements.iter().any(|e| e.name == "chunk")
        && vertex.is_some_and(|v| v.properties.iter().any(|p| p.name == "packed_position"))
}

/// One element's records, decoded on demand (a million splats' SH would be
/// hundreds of megabytes as floats).
struct Columns<'a> {
    element: &'a PlyElement,
    data: &'a [u8],
    stride: usize,
    offsets: Vec<usize>,
    big_endian: bool,
}

impl Columns<'_> {
    fn column(&self, name: &str) -> Result<usize, PlyProblem> {
        self.element
            .properties
            .iter()
            .position(|p| p.name == name)
            .ok_or_else(|| PlyProblem::MissingProperty(format!("{name} (element \"{}\")", self.element.name)))
    }

    fn get(&self, row: usize, col: usize) -> f64 {
        let at = row * self.stride + self.offsets[col];
        self.element.properties[col].ty.decode(&self.data[at..], self.big_endian)
    }
}

/// Locates every element's records in file order; lists are refused (the layout has none).
fn read_elements<'a>(bytes: &'a [u8], header: &'a Header) -> Result<Vec<Columns<'a>>, PlyProblem> {
    let big_endian = match header.encoding {
        Encoding::BinaryLittleEndian => false,
        Encoding::BinaryBigEndian => true,
        Encoding::Ascii => return Err(PlyProblem::CompressedAscii),
    };
    let mut pos = header.data_start;
    let mut out = Vec::new();
    for el in &header.elements {
        let Some(stride) = el.fixed_stride() else {
            let name = el.properties.iter().find(|p| p.list_len.is_some()).map(|p| p.name.clone()).unwrap_or_default();
            return Err(PlyProblem::ListInVertex(name));
        };
        let found = bytes.len() - pos;
        let Some(needed) = stride.checked_mul(el.count).filter(|&n| n <= found) else {
            return Err(PlyProblem::TruncatedElement(el.name.clone()));
        };
        let offsets = el.properties.iter().scan(0, |off, p| Some(std::mem::replace(off, *off + p.ty.size()))).collect();
        out.push(Columns { element: el, data: &bytes[pos..pos + needed], stride, offsets, big_endian });
        pos += needed;
    }
    Ok(out)
}

fn unorm(word: u32, shift: u32, bits: u32) -> f32 {
    let max = (1u32 << bits) - 1;
    ((word >> shift) & max) as f32 / max as f32
}

fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

/// Decodes a compressed PLY (after its header was parsed).
pub fn decode(bytes: &[u8], header: &Header) -> Result<GaussianSet, PlyProblem> {
    // Counts first: a wrong chunk count would otherwise read as truncation.
    let count = |name: &str| header.elements.iter().find(|e| e.name == name).map(|e| e.count);
    let n = count("vertex").ok_or(PlyProblem::NoVertexElement)?;
    let chunks = count("chunk").ok_or(PlyProblem::NoChunkElement)?;
    if chunks != n.div_ceil(CHUNK) {
        return Err(PlyProblem::ChunkCount { chunks, splats: n });
    }
    let elements = read_elements(bytes, header)?;
    let find = |name: &str| elements.iter().find(|c| c.element.name == name);
    let chunk = find("chunk").ok_or(PlyProblem::NoChunkElement)?;
    let vertex = find("vertex").ok_or(PlyProblem::NoVertexElement)?;
    let chunk_cols: Vec<usize> = CHUNK_PROPS[..12].iter().map(|p| chunk.column(p)).collect::<Result<_, _>>()?;
    // The newer layout adds colour ranges; the older one stores colours raw.
    let colour_cols: Option<Vec<usize>> = CHUNK_PROPS[12..].iter().map(|p| chunk.column(p).ok()).collect();
    let vcols: Vec<usize> = VERTEX_PROPS.iter().map(|p| vertex.column(p)).collect::<Result<_, _>>()?;
    let sh = find("sh");
    let (degree, sh_cols) = match sh {
        None => (0, Vec::new()),
        Some(sh) => {
            let rest = sh.element.properties.len();
            let degree = sh_degree_for_coeffs(rest / 3 + 1).filter(|_| rest % 3 == 0 && rest > 0);
            let degree = degree.ok_or(PlyProblem::ShRestCount(rest))?;
            if sh.element.count != n {
                return Err(PlyProblem::ShRows { rows: sh.element.count, splats: n });
            }
            (degree, (0..rest).map(|i| sh.column(&format!("f_rest_{i}"))).collect::<Result<Vec<_>, _>>()?)
        }
    };
    let k = sh_coeff_count(degree);
    let mut set = GaussianSet::empty(degree);
    let mut coeffs = vec![[0.0f32; 3]; k];
    for i in 0..n {
        let c = i / CHUNK;
        let range: Vec<f32> = chunk_cols.iter().map(|&col| chunk.get(c, col) as f32).collect();
        let word = |j: usize| vertex.get(i, vcols[j]) as u32;
        let (p, r, s, col) = (word(0), word(1), word(2), word(3));
        let t = [unorm(p, 21, 11), unorm(p, 11, 10), unorm(p, 0, 11)];
        let mean = [0, 1, 2].map(|a| lerp(range[a], range[3 + a], t[a]));
        let t = [unorm(s, 21, 11), unorm(s, 11, 10), unorm(s, 0, 11)];
        let log_scale = [0, 1, 2].map(|a| lerp(range[6 + a], range[9 + a], t[a]));
        let rgb = [unorm(col, 24, 8), unorm(col, 16, 8), unorm(col, 8, 8)];
        let rgb = match &colour_cols {
            Some(cc) => [0, 1, 2].map(|a| lerp(chunk.get(c, cc[a]) as f32, chunk.get(c, cc[3 + a]) as f32, rgb[a])),
            None => rgb,
        };
        coeffs[0] = rgb.map(|v| (v - 0.5) / SH_C0);
        let alpha = unorm(col, 0, 8).clamp(0.5 / 255.0, 1.0 - 0.5 / 255.0);
        if let Some(sh) = sh {
            // f_rest is channel-major, as in the uncompressed PLY.
            for ch in 0..3 {
                for j in 1..k {
                    let b = sh.get(i, sh_cols[ch * (k - 1) + (j - 1)]) as u8;
                    let v = match b {
                        0 => 0.0,
                        255 => 1.0,
                        b => (b as f32 + 0.5) / 256.0,
                    };
                    coeffs[j][ch] = (v - 0.5) * 8.0;
                }
            }
        }
        set.push(mean, log_scale, rotation_decode(r), logit(alpha), &coeffs);
    }
    Ok(set)
}

fn rotation_decode(word: u32) -> [f32; 4] {
    let scale = std::f32::consts::SQRT_2;
    let a = (unorm(word, 20, 10) - 0.5) * scale;
    let b = (unorm(word, 10, 10) - 0.5) * scale;
    let c = (unorm(word, 0, 10) - 0.5) * scale;
    let m = (1.0 - (a * a + b * b + c * c)).max(0.0).sqrt();
    match word >> 30 {
        0 => [m, a, b, c],
        1 => [a, m, b, c],
        2 => [a, b, m, c],
        _ => [a, b, c, m],
    }
}

fn pack_unorm(v: f32, bits: u32) -> u32 {
    let max = ((1u32 << bits) - 1) as f32;
    (v * max + 0.5).floor().clamp(0.0, max) as u32
}

fn rotation_encode(q: [f32; 4]) -> u32 {
    let mut q = normalize_quat(q);
    let largest = (0..4).fold(0, |m, i| if q[i].abs() > q[m].abs() { i } else { m });
    if q[largest] < 0.0 {
        q = q.map(|v| -v);
    }
    let mut word = largest as u32;
    for (i, v) in q.iter().enumerate() {
        if i != largest {
            word = (word << 10) | pack_unorm(v * std::f32::consts::FRAC_1_SQRT_2 + 0.5, 10);
        }
    }
    word
}

/// Where `v` lies in `[lo, hi]`, 0 for an empty range.
fn place(v: f32, lo: f32, hi: f32) -> f32 {
    if hi - lo < 1e-5 {
        0.0
    } else {
        ((v - lo) / (hi - lo)).clamp(0.0, 1.0)
    }
}

fn min_max(values: impl Iterator<Item = f32>) -> (f32, f32) {
    values.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// The order along a 10-bit-per-axis Morton curve over the set's bounds.
fn morton_order(set: &GaussianSet) -> Vec<usize> {
    let Some((lo, hi)) = set.bounds() else { return Vec::new() };
    let spread = |v: u32| {
        let mut x = u64::from(v & 0x3ff);
        x = (x | (x << 16)) & 0x0300_00ff;
        x = (x | (x << 8)) & 0x0300_f00f;
        x = (x | (x << 4)) & 0x030c_30c3;
        (x | (x << 2)) & 0x0924_9249
    };
    let mut keyed: Vec<(u64, usize)> = set
        .means
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let q = [0, 1, 2].map(|a| (place(m[a], lo[a], hi[a]) * 1023.0) as u32);
            (spread(q[0]) | (spread(q[1]) << 1) | (spread(q[2]) << 2), i)
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Encodes `set` as a compressed PLY (the 18-float chunk layout), splats in Morton order.
pub fn encode(set: &GaussianSet) -> Vec<u8> {
    let n = set.len();
    let k = sh_coeff_count(set.sh_degree);
    let chunks = n.div_ceil(CHUNK);
    let mut out = String::from("ply\nformat binary_little_endian 1.0\ncomment compressed PLY written by ttt-studio\n");
    out += &format!("element chunk {chunks}\n");
    for p in CHUNK_PROPS {
        out += &format!("property float {p}\n");
    }
    out += &format!("element vertex {n}\n");
    for p in VERTEX_PROPS {
        out += &format!("property uint {p}\n");
    }
    if k > 1 {
        out += &format!("element sh {n}\n");
        for i in 0..3 * (k - 1) {
            out += &format!("property uchar f_rest_{i}\n");
        }
    }
    out += "end_header\n";
    let order = morton_order(set);
    let mut chunk_floats = Vec::with_capacity(chunks * 18);
    let mut words = Vec::with_capacity(n * 4);
    let mut sh_bytes = Vec::with_capacity(n * 3 * (k - 1));
    let colour = |i: usize| set.sh[i * k].map(|d| d * SH_C0 + 0.5);
    for members in order.chunks(CHUNK) {
        let axis = |f: &dyn Fn(usize) -> f32| min_max(members.iter().map(|&i| f(i)));
        let pos: Vec<(f32, f32)> = (0..3).map(|a| axis(&|i| set.means[i][a])).collect();
        let scale: Vec<(f32, f32)> = (0..3)
            .map(|a| {
                let (lo, hi) = axis(&|i| set.log_scales[i][a]);
                (lo.clamp(-20.0, 20.0), hi.clamp(-20.0, 20.0))
            })
            .collect();
        let rgb: Vec<(f32, f32)> = (0..3).map(|a| axis(&|i| colour(i)[a])).collect();
        for ranges in [&pos, &scale, &rgb] {
            chunk_floats.extend(ranges.iter().map(|r| r.0));
            chunk_floats.extend(ranges.iter().map(|r| r.1));
        }
        for &i in members {
            let pack_111011 = |v: [f32; 3], r: &[(f32, f32)]| {
                let t: Vec<f32> = (0..3).map(|a| place(v[a], r[a].0, r[a].1)).collect();
                (pack_unorm(t[0], 11) << 21) | (pack_unorm(t[1], 10) << 11) | pack_unorm(t[2], 11)
            };
            let c = colour(i);
            let t: Vec<u32> = (0..3).map(|a| pack_unorm(place(c[a], rgb[a].0, rgb[a].1), 8)).collect();
            let alpha = pack_unorm(sigmoid(set.opacity_logits[i]), 8);
            words.push(pack_111011(set.means[i], &pos));
            words.push(rotation_encode(set.rotations[i]));
            words.push(pack_111011(set.log_scales[i], &scale));
            words.push((t[0] << 24) | (t[1] << 16) | (t[2] << 8) | alpha);
            let coeffs = &set.sh[i * k..(i + 1) * k];
            for ch in 0..3 {
                sh_bytes
                    .extend(coeffs[1..].iter().map(|c| ((c[ch] / 8.0 + 0.5) * 256.0).trunc().clamp(0.0, 255.0) as u8));
            }
        }
    }
    let mut bytes = out.into_bytes();
    bytes.reserve(chunk_floats.len() * 4 + words.len() * 4 + sh_bytes.len());
    bytes.extend(chunk_floats.iter().flat_map(|f| f.to_le_bytes()));
    bytes.extend(words.iter().flat_map(|w| w.to_le_bytes()));
    bytes.extend(sh_bytes);
    bytes
}

#[cfg(test)]
mod tests;
