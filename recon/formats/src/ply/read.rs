//! Decoding the vertex element of a 3DGS PLY into a `GaussianSet`.

use std::io::Read;
use std::path::Path;

use rayon::prelude::*;

use super::header::{parse_header, Encoding, Header, PlyElement, ScalarType};
use super::{PlyError, PlyProblem};
use ttt_scene::gaussians::GaussianSet;
use ttt_scene::sh::{sh_coeff_count, sh_degree_for_coeffs};

/// Reads a 3DGS PLY file.
pub fn read_ply(path: &Path) -> Result<GaussianSet, PlyError> {
    read_ply_with_progress(path, &mut |_| {})
}

/// Reads a 3DGS PLY file, calling `progress` with the fraction done (0..=1).
pub fn read_ply_with_progress(path: &Path, progress: &mut dyn FnMut(f32)) -> Result<GaussianSet, PlyError> {
    let _span = tracing::info_span!("read_ply", path = %path.display()).entered();
    let bytes = read_file_with_progress(path, progress).map_err(|e| PlyError::new(path, e))?;
    let set = parse_ply(&bytes, &mut |f| progress(0.5 + 0.5 * f)).map_err(|p| PlyError::new(path, p))?;
    tracing::info!(gaussians = set.len(), sh_degree = set.sh_degree, "read PLY");
    Ok(set)
}

fn read_file_with_progress(path: &Path, progress: &mut dyn FnMut(f32)) -> std::io::Result<Vec<u8>> {
    let mut file = std::fs::File::open(path)?;
    let total = file.metadata()?.len() as usize;
    let mut bytes = Vec::with_capacity(total);
    let mut chunk = vec![0u8; 8 << 20];
    loop {
        let n = file.read(&mut chunk)?;
        if n == 0 {
            break;
        }
        bytes.extend_from_slice(&chunk[..n]);
        progress(0.5 * bytes.len() as f32 / total.max(1) as f32);
    }
    Ok(bytes)
}

/// Where each field of a Gaussian sits among the vertex properties.
struct FieldMap {
    mean: [usize; 3],
    dc: [usize; 3],
    rest: Vec<usize>,
    opacity: usize,
    scale: [usize; 3],
    rot: [usize; 4],
    degree: u32,
}

impl FieldMap {
    fn new(el: &PlyElement) -> Result<Self, PlyProblem> {
        let find = |name: &str| {
            el.properties
                .iter()
                .position(|p| p.name == name)
                .ok_or_else(|| PlyProblem::MissingProperty(name.to_string()))
        };
        let rest_count = el.properties.iter().filter(|p| p.name.starts_with("f_rest_")).count();
        let per_channel = rest_count / 3 + 1;
        let degree = match sh_degree_for_coeffs(per_channel) {
            Some(d) if rest_count % 3 == 0 => d,
            _ => return Err(PlyProblem::ShRestCount(rest_count)),
        };
        let rest = (0..rest_count).map(|i| find(&format!("f_rest_{i}"))).collect::<Result<_, _>>()?;
        let map = Self {
            mean: [find("x")?, find("y")?, find("z")?],
            dc: [find("f_dc_0")?, find("f_dc_1")?, find("f_dc_2")?],
            rest,
            opacity: find("opacity")?,
            scale: [find("scale_0")?, find("scale_1")?, find("scale_2")?],
            rot: [find("rot_0")?, find("rot_1")?, find("rot_2")?, find("rot_3")?],
            degree,
        };
        for &i in map.all() {
            if el.properties[i].list_len.is_some() {
                return Err(PlyProblem::ListInVertex(el.properties[i].name.clone()));
            }
        }
        Ok(map)
    }

    fn all(&self) -> impl Iterator<Item = &usize> {
        self.mean.iter().chain(&self.dc).chain(&self.rest).chain([&self.opacity]).chain(&self.scale).chain(&self.rot)
    }

    /// Builds one Gaussian's fields from a value lookup by property index.
    fn gaussian(&self, v: impl Fn(usize) -> f32) -> Decoded {
        let k = sh_coeff_count(self.degree);
        let mut sh = [[0.0f32; 3]; 16];
        for c in 0..3 {
            sh[0][c] = v(self.dc[c]);
            // f_rest is channel-major: all of red's higher coefficients, then green's, then blue's.
            for i in 1..k {
                sh[i][c] = v(self.rest[c * (k - 1) + (i - 1)]);
            }
        }
        Decoded {
            mean: self.mean.map(&v),
            log_scale: self.scale.map(&v),
            rot: self.rot.map(&v),
            opacity: v(self.opacity),
            sh,
        }
    }
}

struct Decoded {
    mean: [f32; 3],
    log_scale: [f32; 3],
    rot: [f32; 4],
    opacity: f32,
    sh: [[f32; 3]; 16],
}

fn assemble(decoded: Vec<Decoded>, degree: u32) -> GaussianSet {
    let k = sh_coeff_count(degree);
    let mut set = GaussianSet::empty(degree);
    set.means.reserve(decoded.len());
    set.sh.reserve(decoded.len() * k);
    for d in decoded {
        set.push(d.mean, d.log_scale, d.rot, d.opacity, &d.sh[..k]);
    }
    set
}

/// Parses the bytes of a PLY file (`progress` gets the fraction decoded).
pub fn parse_ply(bytes: &[u8], progress: &mut dyn FnMut(f32)) -> Result<GaussianSet, PlyProblem> {
    let header = parse_header(bytes)?;
    if super::compressed::is_compressed(&header) {
        let set = super::compressed::decode(bytes, &header)?;
        progress(1.0);
        return Ok(set);
    }
    let vi = header.elements.iter().position(|e| e.name == "vertex").ok_or(PlyProblem::NoVertexElement)?;
    let map = FieldMap::new(&header.elements[vi])?;
    let decoded = match header.encoding {
        Encoding::Ascii => decode_ascii(bytes, &header, vi, &map, progress)?,
        Encoding::BinaryLittleEndian => decode_binary(bytes, &header, vi, &map, false, progress)?,
        Encoding::BinaryBigEndian => decode_binary(bytes, &header, vi, &map, true, progress)?,
    };
    progress(1.0);
    Ok(assemble(decoded, map.degree))
}

/// Skips the binary records of an element that precedes the vertices.
fn skip_binary_element(bytes: &[u8], mut pos: usize, el: &PlyElement, be: bool) -> Result<usize, PlyProblem> {
    let truncated = || PlyProblem::TruncatedElement(el.name.clone());
    if let Some(stride) = el.fixed_stride() {
        let end = pos.checked_add(stride.checked_mul(el.count).ok_or_else(truncated)?).ok_or_else(truncated)?;
        return if end <= bytes.len() { Ok(end) } else { Err(truncated()) };
    }
    for _ in 0..el.count {
        for p in &el.properties {
            let n = match p.list_len {
                Some(lt) => {
                    let b = bytes.get(pos..pos + lt.size()).ok_or_else(truncated)?;
                    pos += lt.size();
                    lt.decode(b, be).max(0.0) as usize
                }
                None => 1,
            };
            pos += n * p.ty.size();
            if pos > bytes.len() {
                return Err(truncated());
            }
        }
    }
    Ok(pos)
}

fn decode_binary(
    bytes: &[u8],
    header: &Header,
    vi: usize,
    map: &FieldMap,
    be: bool,
    progress: &mut dyn FnMut(f32),
) -> Result<Vec<Decoded>, PlyProblem> {
    let mut pos = header.data_start;
    for el in &header.elements[..vi] {
        pos = skip_binary_element(bytes, pos, el, be)?;
    }
    let el = &header.elements[vi];
    let Some(stride) = el.fixed_stride() else {
        let name = el.properties.iter().find(|p| p.list_len.is_some()).map(|p| p.name.clone()).unwrap_or_default();
        return Err(PlyProblem::ListInVertex(name));
    };
    let found = bytes.len() - pos;
    let needed = stride.checked_mul(el.count);
    if needed.is_none_or(|n| n > found) {
        return Err(PlyProblem::Truncated { declared: el.count, needed: needed.unwrap_or(usize::MAX), found });
    }
    let mut offsets = Vec::with_capacity(el.properties.len());
    let mut off = 0;
    for p in &el.properties {
        offsets.push(off);
        off += p.ty.size();
    }
    let types: Vec<ScalarType> = el.properties.iter().map(|p| p.ty).collect();
    let data = &bytes[pos..pos + stride * el.count];
    // Decode in parallel blocks so progress can be reported between them.
    const BLOCK: usize = 1 << 16;
    let mut out = Vec::with_capacity(el.count);
    for (bi, block) in data.chunks(stride * BLOCK).enumerate() {
        let part: Vec<Decoded> = block
            .par_chunks_exact(stride)
            .map(|rec| map.gaussian(|i| types[i].decode(&rec[offsets[i]..], be) as f32))
            .collect();
        out.extend(part);
        progress(((bi + 1) * BLOCK).min(el.count) as f32 / el.count.max(1) as f32);
    }
    Ok(out)
}

fn decode_ascii(
    bytes: &[u8],
    header: &Header,
    vi: usize,
    map: &FieldMap,
    progress: &mut dyn FnMut(f32),
) -> Result<Vec<Decoded>, PlyProblem> {
    let text = std::str::from_utf8(&bytes[header.data_start..]).map_err(|e| PlyProblem::AsciiValue {
        line: header.header_lines + 1,
        message: format!("not valid text ({e})"),
    })?;
    // One record per line; blank lines are tolerated.
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    for el in &header.elements[..vi] {
        for _ in 0..el.count {
            lines.next().ok_or_else(|| PlyProblem::TruncatedElement(el.name.clone()))?;
        }
    }
    let el = &header.elements[vi];
    // The header count is untrusted: never reserve more than the text could hold.
    let mut out = Vec::with_capacity(el.count.min(text.len() / (2 * el.properties.len().max(1))));
    let mut values = vec![0.0f32; el.properties.len()];
    for n in 0..el.count {
        let Some((idx, line)) = lines.next() else {
            return Err(PlyProblem::TruncatedAscii { declared: el.count, found: n });
        };
        let line_no = header.header_lines + idx + 1;
        let mut words = line.split_whitespace();
        for (p, slot) in el.properties.iter().zip(values.iter_mut()) {
            if p.list_len.is_some() {
                return Err(PlyProblem::ListInVertex(p.name.clone()));
            }
            let w = words.next().ok_or_else(|| PlyProblem::AsciiValue {
                line: line_no,
                message: format!("expected {} values, the line ends before \"{}\"", el.properties.len(), p.name),
            })?;
            *slot = w.parse::<f64>().map_err(|_| PlyProblem::AsciiValue {
                line: line_no,
                message: format!("\"{w}\" is not a number (property \"{}\")", p.name),
            })? as f32;
        }
        out.push(map.gaussian(|i| values[i]));
        if n % 65536 == 0 {
            progress(n as f32 / el.count.max(1) as f32);
        }
    }
    Ok(out)
}
