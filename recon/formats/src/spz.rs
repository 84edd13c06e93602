//! Niantic's SPZ: quantised Gaussians, written from the published format
//! description (github.com/nianticlabs/spz, README "File Format").
//!
//! Versions 2 and 3 are one gzip stream: a 16-byte header (magic `NGSP`,
//! version, point count, SH degree, fractional bits, flags, reserved) and then
//! the attributes one after another, not interleaved: positions (24-bit signed
//! fixed point, `fractional_bits` of fraction), alphas (sigmoid x 255),
//! colours (the SH DC term x 0.15 x 255 + 127.5), scales ((ln s + 10) x 16),
//! rotations (v2: x y z of the quaternion with w >= 0, each `q x 127.5 + 127.5`;
//! v3: "smallest three", a 32-bit word: the index of the largest component in
//! the top 2 bits, then per other component a sign bit and 9 bits of
//! magnitude / (1/sqrt 2)), and the higher SH coefficients (`x x 128 + 128`,
//! coefficient-major, rgb within). Version 4 drops gzip: a 32-byte plain
//! header (adds the stream count and the offset of a table of contents), the
//! table (compressed and uncompressed size per stream, u64 each) and one ZSTD
//! stream per non-empty attribute, in the same order.
//!
//! Early tools also wrote the v2 payload without gzip; that is read too.
//!
//! Frame: SPZ's own convention is RUB (OpenGL), but the tools users convert
//! with (`splat-transform`, Niantic's `ply_to_spz` without a `from` system)
//! store the PLY's values unchanged. We read and write values as stored, like
//! them; [`rub_to_ply_frame`] turns a file that holds RUB data into PLY's RDF.
//!
//! Quantisation (per value, from the encodings above, checked in the tests):
//! positions 2^-(f+1) with f = 12 fractional bits where the coordinates fit in
//! +-2048 (fewer bits for larger scenes); log-scales 1/32 (clamped to
//! [-10, 5.94]); opacity 0.5/255 after the sigmoid; DC 0.5/(0.15 x 255) = 0.013;
//! quaternion components 0.5/511/sqrt 2 = 7e-4 for the three stored (v3),
//! the fourth (rebuilt from the unit norm) 4.5e-3, under half a degree; higher SH with the
//! reference's buckets, 5 bits for degree 1 and 4 for the rest: 4.5/128 and
//! 8.5/128 (8 bits each with [`SpzWriteOptions::full_sh`]: 0.5/128).

use std::io::Read;

use ttt_scene::gaussians::{logit, normalize_quat, sigmoid, GaussianSet};
use ttt_scene::sh::sh_coeff_count;

/// `NGSP` as a little-endian u32.
const MAGIC: u32 = 0x5053_474e;
/// The legacy (gzip) header's size.
const LEGACY_HEADER: usize = 16;
/// The v4 header's size.
const NGSP_HEADER: usize = 32;
/// SPZ stores colours with this scale, not SH_C0.
const COLOR_SCALE: f32 = 0.15;
/// The largest degree SPZ carries; we keep up to 3 and drop degree 4's band.
const SPZ_MAX_DEGREE: u32 = 4;
/// Bound on the compression ratio (deflate's own limit is about 1032:1), so a
/// header claiming billions of points in a small file is refused before any
/// allocation; positions alone take 9 bytes a point.
const MAX_RATIO: u64 = 1032;
const MIN_BYTES_PER_POINT: u64 = 9;

/// Why an SPZ file cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum SpzError {
    #[error("not an SPZ file (neither a gzip stream nor an NGSP header)")]
    NotSpz,
    #[error("the gzip stream is damaged: {0}")]
    Gzip(std::io::Error),
    #[error("the decompressed data does not start with the NGSP magic")]
    BadMagic,
    #[error("SPZ version {0} is not supported (2, 3 and 4 are read)")]
    Version(u32),
    #[error("SH degree {0} in the header: SPZ allows 0 to 4")]
    ShDegree(u8),
    #[error("{fractional_bits} fractional bits: positions are 24-bit, at most 23 can be fraction")]
    FractionalBits { fractional_bits: u8 },
    #[error("the header claims {declared} points, more than a {bytes}-byte file can hold")]
    TooManyPoints { declared: u32, bytes: usize },
    #[error("truncated: {needed} bytes of attributes expected, {found} found")]
    Truncated { needed: usize, found: usize },
    #[error("the table of contents lies outside the file (offset {offset}, {streams} streams, {bytes} bytes)")]
    Toc { offset: u32, streams: u8, bytes: usize },
    #[error("stream {index} ({name}): the table says {found} bytes uncompressed, {expected} expected")]
    StreamSize { index: usize, name: &'static str, expected: usize, found: u64 },
    #[error("{streams} streams in the table, {expected} expected for these attributes")]
    StreamCount { streams: u8, expected: usize },
    #[error("stream {index} ({name}) runs past the end of the file")]
    StreamBounds { index: usize, name: &'static str },
    #[error("stream {index} ({name}) is not valid ZSTD data: {error}")]
    Zstd { index: usize, name: &'static str, error: std::io::Error },
    #[error("invalid Gaussian set: {0}")]
    Invalid(String),
    #[error("a coordinate of {0} is too large for 24-bit fixed point positions (|x| < 8388607)")]
    PositionRange(f32),
    #[error("compression failed: {0}")]
    Compress(std::io::Error),
}

/// What the header said, beside the Gaussians.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SpzInfo {
    /// The file's version (2, 3 or 4).
    pub version: u32,
    /// Trained with antialiasing (mip-splatting), flag 0x1.
    pub antialiased: bool,
    /// The SH degree stored; degree 4 is read and its band dropped.
    pub stored_sh_degree: u32,
}

/// How to write an SPZ file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SpzWriteOptions {
    /// 3 (gzip, smallest-three rotations; what every reader takes) or 4 (ZSTD streams).
    pub version: u32,
    /// Bits kept of each degree-1 SH coefficient (1..=8; the reference's 5).
    pub sh1_bits: u8,
    /// Bits kept of each higher SH coefficient (1..=8; the reference's 4).
    pub sh_rest_bits: u8,
}

impl Default for SpzWriteOptions {
    fn default() -> Self {
        Self { version: 3, sh1_bits: 5, sh_rest_bits: 4 }
    }
}

impl SpzWriteOptions {
    /// All 8 bits of every SH coefficient (larger files, 0.5/128 error).
    pub fn full_sh(self) -> Self {
        Self { sh1_bits: 8, sh_rest_bits: 8, ..self }
    }
}

/// The attributes in file order, with their bytes per point.
struct Layout {
    n: usize,
    rotation_bytes: usize,
    sh_bytes: usize,
}

const STREAM_NAMES: [&str; 6] = ["positions", "alphas", "colors", "scales", "rotations", "sh"];

impl Layout {
    fn new(n: usize, version: u32, degree: u32) -> Self {
        let rest = sh_coeff_count(degree) - 1;
        Self { n, rotation_bytes: if version >= 3 { 4 } else { 3 }, sh_bytes: rest * 3 }
    }

    /// Bytes of each attribute stream, in file order.
    fn sizes(&self) -> [usize; 6] {
        let n = self.n;
        [n * 9, n, n * 3, n * 3, n * self.rotation_bytes, n * self.sh_bytes]
    }

    fn total(&self) -> usize {
        self.sizes().iter().sum()
    }
}

/// The header fields both layouts share.
struct Header {
    version: u32,
    points: u32,
    sh_degree: u8,
    fractional_bits: u8,
    flags: u8,
}

impl Header {
    fn parse(b: &[u8]) -> Result<Self, SpzError> {
        let u32_at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        if u32_at(0) != MAGIC {
            return Err(SpzError::BadMagic);
        }
        let header =
            Self { version: u32_at(4), points: u32_at(8), sh_degree: b[12], fractional_bits: b[13], flags: b[14] };
        if !(2..=4).contains(&header.version) {
            return Err(SpzError::Version(header.version));
        }
        if u32::from(header.sh_degree) > SPZ_MAX_DEGREE {
            return Err(SpzError::ShDegree(header.sh_degree));
        }
        if header.fractional_bits > 23 {
            return Err(SpzError::FractionalBits { fractional_bits: header.fractional_bits });
        }
        Ok(header)
    }

    /// Refuses point counts the file's size cannot back.
    fn check_points(&self, file_bytes: usize) -> Result<(), SpzError> {
        let max = (file_bytes as u64).saturating_mul(MAX_RATIO) / MIN_BYTES_PER_POINT;
        if u64::from(self.points) > max {
            return Err(SpzError::TooManyPoints { declared: self.points, bytes: file_bytes });
        }
        Ok(())
    }

    fn layout(&self) -> Layout {
        Layout::new(self.points as usize, self.version, u32::from(self.sh_degree))
    }
}

/// Decodes an SPZ file (any of versions 2 to 4) into a set and what its header said.
pub fn parse_spz(bytes: &[u8]) -> Result<(GaussianSet, SpzInfo), SpzError> {
    let (header, data) = if bytes.starts_with(&[0x1f, 0x8b]) {
        read_gzip(bytes)?
    } else if bytes.len() >= LEGACY_HEADER && bytes[..4] == MAGIC.to_le_bytes() && bytes[4..8] != 4u32.to_le_bytes() {
        read_raw_legacy(bytes)?
    } else if bytes.len() >= NGSP_HEADER && bytes[..4] == MAGIC.to_le_bytes() {
        read_ngsp(bytes)?
    } else {
        return Err(SpzError::NotSpz);
    };
    let set = unpack(&header, &data)?;
    let info = SpzInfo {
        version: header.version,
        antialiased: header.flags & 1 != 0,
        stored_sh_degree: u32::from(header.sh_degree),
    };
    Ok((set, info))
}

/// v2/v3: one gzip stream holding the 16-byte header and the attributes.
fn read_gzip(bytes: &[u8]) -> Result<(Header, Vec<u8>), SpzError> {
    let mut stream = flate2::read::GzDecoder::new(bytes);
    let mut head = [0u8; LEGACY_HEADER];
    stream.read_exact(&mut head).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => SpzError::Truncated { needed: LEGACY_HEADER, found: 0 },
        _ => SpzError::Gzip(e),
    })?;
    let header = Header::parse(&head)?;
    if header.version == 4 {
        // v4 is never gzipped; a gzip stream claiming it is damaged.
        return Err(SpzError::Version(4));
    }
    header.check_points(bytes.len())?;
    let needed = header.layout().total();
    // Read at most what the header promises: the buffer grows with the data
    // actually there, never with the claim.
    let mut data = Vec::new();
    stream.by_ref().take(needed as u64).read_to_end(&mut data).map_err(SpzError::Gzip)?;
    if data.len() < needed {
        return Err(SpzError::Truncated { needed, found: data.len() });
    }
    Ok((header, data))
}

/// A v2/v3 payload that was never gzipped (early tools wrote these; splat-transform reads them).
fn read_raw_legacy(bytes: &[u8]) -> Result<(Header, Vec<u8>), SpzError> {
    let header = Header::parse(&bytes[..LEGACY_HEADER])?;
    let needed = header.layout().total();
    let data = &bytes[LEGACY_HEADER..];
    if data.len() < needed {
        return Err(SpzError::Truncated { needed, found: data.len() });
    }
    Ok((header, data[..needed].to_vec()))
}

/// v4: the plain header, a table of contents and one ZSTD stream per attribute.
fn read_ngsp(bytes: &[u8]) -> Result<(Header, Vec<u8>), SpzError> {
    let header = Header::parse(&bytes[..NGSP_HEADER])?;
    if header.version < 4 {
        return Err(SpzError::NotSpz);
    }
    header.check_points(bytes.len())?;
    let streams = bytes[15];
    let toc = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let toc_end = (toc as usize).checked_add(streams as usize * 16);
    let toc_err = || SpzError::Toc { offset: toc, streams, bytes: bytes.len() };
    if (toc as usize) < NGSP_HEADER || toc_end.is_none_or(|e| e > bytes.len()) {
        return Err(toc_err());
    }
    let sizes = header.layout().sizes();
    let present: Vec<usize> = (0..6).filter(|&i| sizes[i] > 0).collect();
    if streams as usize != present.len() {
        return Err(SpzError::StreamCount { streams, expected: present.len() });
    }
    let mut data = Vec::with_capacity(sizes.iter().sum());
    let mut at = toc_end.ok_or_else(toc_err)?;
    for (index, &attr) in present.iter().enumerate() {
        let entry = toc as usize + index * 16;
        let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
        let (compressed, uncompressed) = (u64_at(entry), u64_at(entry + 8));
        let name = STREAM_NAMES[attr];
        if uncompressed != sizes[attr] as u64 {
            return Err(SpzError::StreamSize { index, name, expected: sizes[attr], found: uncompressed });
        }
        let end = usize::try_from(compressed).ok().and_then(|c| at.checked_add(c)).filter(|&e| e <= bytes.len());
        let end = end.ok_or(SpzError::StreamBounds { index, name })?;
        // `capacity` bounds the output: a stream that inflates past its size is an error.
        let out = zstd::bulk::decompress(&bytes[at..end], sizes[attr]).map_err(|error| SpzError::Zstd {
            index,
            name,
            error,
        })?;
        if out.len() != sizes[attr] {
            return Err(SpzError::StreamSize { index, name, expected: sizes[attr], found: out.len() as u64 });
        }
        data.extend_from_slice(&out);
        at = end;
    }
    Ok((header, data))
}

/// The attribute bytes (file order, concatenated) to a set.
fn unpack(header: &Header, data: &[u8]) -> Result<GaussianSet, SpzError> {
    let layout = header.layout();
    let sizes = layout.sizes();
    if data.len() < layout.total() {
        return Err(SpzError::Truncated { needed: layout.total(), found: data.len() });
    }
    let mut parts = [&data[..0]; 6];
    let mut at = 0;
    for (part, size) in parts.iter_mut().zip(sizes) {
        *part = &data[at..at + size];
        at += size;
    }
    let [positions, alphas, colors, scales, rotations, sh] = parts;
    let stored_degree = u32::from(header.sh_degree);
    let degree = stored_degree.min(3);
    let (stored_rest, kept_rest) = (sh_coeff_count(stored_degree) - 1, sh_coeff_count(degree) - 1);
    let unit = 1.0 / (1u32 << header.fractional_bits) as f32;
    let mut set = GaussianSet::empty(degree);
    let mut coeffs = vec![[0.0f32; 3]; kept_rest + 1];
    for i in 0..layout.n {
        let p = &positions[i * 9..i * 9 + 9];
        let mean = [0, 1, 2].map(|a| fixed24(&p[a * 3..a * 3 + 3]) as f32 * unit);
        let log_scale = [0, 1, 2].map(|a| scales[i * 3 + a] as f32 / 16.0 - 10.0);
        let r = &rotations[i * layout.rotation_bytes..(i + 1) * layout.rotation_bytes];
        let rotation = if layout.rotation_bytes == 4 { smallest_three_decode(r) } else { first_three_decode(r) };
        let alpha = (alphas[i] as f32 / 255.0).clamp(0.5 / 255.0, 1.0 - 0.5 / 255.0);
        coeffs[0] = [0, 1, 2].map(|c| (colors[i * 3 + c] as f32 / 255.0 - 0.5) / COLOR_SCALE);
        let s = &sh[i * stored_rest * 3..];
        for j in 0..kept_rest {
            coeffs[j + 1] = [0, 1, 2].map(|c| (s[j * 3 + c] as f32 - 128.0) / 128.0);
        }
        set.push(mean, log_scale, rotation, logit(alpha), &coeffs);
    }
    Ok(set)
}

fn fixed24(b: &[u8]) -> i32 {
    // Sign-extend by placing the 24 bits at the top of an i32 and shifting back.
    (i32::from_le_bytes([0, b[0], b[1], b[2]])) >> 8
}

/// v2 rotations: x y z with w >= 0 implied; returns (w, x, y, z).
fn first_three_decode(r: &[u8]) -> [f32; 4] {
    let [x, y, z] = [0, 1, 2].map(|c| r[c] as f32 / 127.5 - 1.0);
    let w = (1.0 - (x * x + y * y + z * z)).max(0.0).sqrt();
    [w, x, y, z]
}

/// v3 rotations: the smallest-three word; SPZ's component order is (x, y, z, w).
fn smallest_three_decode(r: &[u8]) -> [f32; 4] {
    let mut word = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
    let largest = (word >> 30) as usize;
    let mut xyzw = [0.0f32; 4];
    let mut sum = 0.0;
    // The encoder shifts each component in after the previous one, so the
    // last component sits in the lowest bits: decode from index 3 down.
    for i in (0..4).rev() {
        if i == largest {
            continue;
        }
        let magnitude = (word & 0x1ff) as f32 / 511.0 * std::f32::consts::FRAC_1_SQRT_2;
        let negative = (word >> 9) & 1 == 1;
        word >>= 10;
        xyzw[i] = if negative { -magnitude } else { magnitude };
        sum += xyzw[i] * xyzw[i];
    }
    xyzw[largest] = (1.0 - sum).max(0.0).sqrt();
    [xyzw[3], xyzw[0], xyzw[1], xyzw[2]]
}

/// Packs a (w, x, y, z) quaternion as the smallest-three word.
fn smallest_three_encode(q: [f32; 4]) -> [u8; 4] {
    let [w, x, y, z] = normalize_quat(q);
    let xyzw = [x, y, z, w];
    let largest = (0..4).fold(0, |m, i| if xyzw[i].abs() > xyzw[m].abs() { i } else { m });
    // q and -q are the same rotation: make the largest positive, so its sign is implied.
    let flip = xyzw[largest] < 0.0;
    let mut word = largest as u32;
    for i in 0..4 {
        if i == largest {
            continue;
        }
        let negative = (xyzw[i] < 0.0) != flip;
        let magnitude = (511.0 * xyzw[i].abs() / std::f32::consts::FRAC_1_SQRT_2).round().min(511.0) as u32;
        word = (word << 10) | (u32::from(negative) << 9) | magnitude;
    }
    word.to_le_bytes()
}

fn to_u8(x: f32) -> u8 {
    x.round().clamp(0.0, 255.0) as u8
}

/// Quantises an SH coefficient to 8 bits, then to the centre of a bucket of `bucket` levels.
fn quantize_sh(x: f32, bucket: i32) -> u8 {
    let q = (x * 128.0).round() as i32 + 128;
    let q = (q + bucket / 2) / bucket * bucket;
    q.clamp(0, 255) as u8
}

/// The fractional bits that keep every coordinate inside 24-bit fixed point (12 at most, the reference's choice).
fn fractional_bits_for(set: &GaussianSet) -> Result<u8, SpzError> {
    let largest = set.means.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
    if !(largest < 8_388_607.0) {
        return Err(SpzError::PositionRange(largest));
    }
    let mut bits = 12u8;
    while bits > 0 && largest * (1u32 << bits) as f32 >= 8_388_607.0 {
        bits -= 1;
    }
    Ok(bits)
}

/// The attribute streams of `set`, in file order.
fn pack(set: &GaussianSet, options: &SpzWriteOptions, fractional_bits: u8) -> [Vec<u8>; 6] {
    let n = set.len();
    let k = sh_coeff_count(set.sh_degree);
    let layout = Layout::new(n, options.version, set.sh_degree);
    let sizes = layout.sizes();
    let [mut positions, mut alphas, mut colors, mut scales, mut rotations, mut sh] =
        sizes.map(Vec::<u8>::with_capacity);
    // In f64: at |x| ~ 100 with 12 fractional bits, x * 4096 in f32 would round to 1/32 of a step.
    let unit = f64::from(1u32 << fractional_bits);
    let bucket = |bits: u8| 1i32 << (8 - bits.clamp(1, 8));
    for i in 0..n {
        for v in set.means[i] {
            let fixed = (f64::from(v) * unit).round() as i32;
            positions.extend_from_slice(&fixed.to_le_bytes()[..3]);
        }
        alphas.push(to_u8(sigmoid(set.opacity_logits[i]) * 255.0));
        let coeffs = &set.sh[i * k..(i + 1) * k];
        colors.extend(coeffs[0].map(|c| to_u8(c * (COLOR_SCALE * 255.0) + 0.5 * 255.0)));
        scales.extend(set.log_scales[i].map(|s| to_u8((s + 10.0) * 16.0)));
        rotations.extend_from_slice(&smallest_three_encode(set.rotations[i]));
        for (j, coeff) in coeffs[1..].iter().enumerate() {
            let b = if j < 3 { bucket(options.sh1_bits) } else { bucket(options.sh_rest_bits) };
            sh.extend(coeff.map(|c| quantize_sh(c, b)));
        }
    }
    [positions, alphas, colors, scales, rotations, sh]
}

fn header_bytes(set: &GaussianSet, version: u32, fractional_bits: u8) -> Vec<u8> {
    let mut h = Vec::with_capacity(NGSP_HEADER);
    h.extend(MAGIC.to_le_bytes());
    h.extend(version.to_le_bytes());
    h.extend((set.len() as u32).to_le_bytes());
    h.extend([set.sh_degree as u8, fractional_bits, 0, 0]);
    h
}

/// Encodes `set` as SPZ (version 3 by default, or 4).
pub fn encode_spz(set: &GaussianSet, options: &SpzWriteOptions) -> Result<Vec<u8>, SpzError> {
    set.validate().map_err(|e| SpzError::Invalid(e.to_string()))?;
    if !(3..=4).contains(&options.version) {
        return Err(SpzError::Version(options.version));
    }
    if u32::try_from(set.len()).is_err() {
        return Err(SpzError::Invalid(format!("{} Gaussians: SPZ counts them in 32 bits", set.len())));
    }
    let fractional_bits = fractional_bits_for(set)?;
    let streams = pack(set, options, fractional_bits);
    let mut header = header_bytes(set, options.version, fractional_bits);
    if options.version == 3 {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        let write = |gz: &mut flate2::write::GzEncoder<Vec<u8>>| -> std::io::Result<()> {
            std::io::Write::write_all(gz, &header)?;
            for s in &streams {
                std::io::Write::write_all(gz, s)?;
            }
            Ok(())
        };
        write(&mut gz).map_err(SpzError::Compress)?;
        return gz.finish().map_err(SpzError::Compress);
    }
    let compressed: Vec<Vec<u8>> = streams
        .iter()
        .filter(|s| !s.is_empty())
        .map(|s| zstd::bulk::compress(s, 12))
        .collect::<Result<_, _>>()
        .map_err(SpzError::Compress)?;
    header[15] = compressed.len() as u8;
    header.extend((NGSP_HEADER as u32).to_le_bytes());
    header.resize(NGSP_HEADER, 0);
    for (c, s) in compressed.iter().zip(streams.iter().filter(|s| !s.is_empty())) {
        header.extend((c.len() as u64).to_le_bytes());
        header.extend((s.len() as u64).to_le_bytes());
    }
    for c in compressed {
        header.extend(c);
    }
    Ok(header)
}

/// Turns a set stored in SPZ's RUB convention into PLY's RDF (a half turn about x; its own inverse).
pub fn rub_to_ply_frame(set: &GaussianSet) -> GaussianSet {
    let half_turn = glam::DQuat::from_rotation_x(std::f64::consts::PI);
    ttt_scene::similarity::Similarity::rotation(half_turn).apply(set)
}

#[cfg(test)]
mod tests;
