//! The 3DGS PLY format: reading every common variant, writing the INRIA layout.
//!
//! Read: ascii, binary little and big endian; properties found by name in any
//! order (INRIA, Brush's reordered layout without normals, tttLRM's uchar
//! normals with `f_rest` padded to 45); any scalar type; unknown properties
//! and other elements ignored; PlayCanvas's compressed layout is recognised by
//! its header ([`compressed`]). Write: exactly the INRIA layout, float32,
//! binary little endian, or the compressed layout.

pub mod compressed;
mod header;
mod read;
mod write;

use std::path::{Path, PathBuf};

pub use header::{Encoding, Header, PlyElement, PlyProperty, ScalarType};
pub use read::{parse_ply, read_ply, read_ply_with_progress};
pub use write::{encode_ply, write_compressed_ply, write_ply};

/// A PLY file could not be read or written: which file, and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}: {problem}", path.display())]
pub struct PlyError {
    /// The file concerned.
    pub path: PathBuf,
    /// What is wrong with it.
    pub problem: PlyProblem,
}

/// What is wrong with a PLY file.
#[derive(Debug, thiserror::Error)]
pub enum PlyProblem {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("the file is empty")]
    Empty,
    #[error("not a PLY file (it does not start with the line \"ply\")")]
    NotPly,
    #[error("header line {line}: {message}")]
    Header { line: usize, message: String },
    #[error("the header has no end_header line")]
    NoEndHeader,
    #[error("the file has no \"vertex\" element")]
    NoVertexElement,
    #[error(
        "the vertex element has no property \"{0}\" (a 3DGS PLY needs x y z f_dc_0..2 opacity scale_0..2 rot_0..3)"
    )]
    MissingProperty(String),
    #[error("{0} f_rest properties: expected 0, 9, 24 or 45 (SH degree 0 to 3)")]
    ShRestCount(usize),
    #[error("property \"{0}\" is a list; vertex properties must be scalars")]
    ListInVertex(String),
    #[error(
        "truncated: the header declares {declared} vertices ({needed} bytes) but only {found} bytes of data follow"
    )]
    Truncated { declared: usize, needed: usize, found: usize },
    #[error("truncated: the header declares {declared} vertices but the data ends after {found}")]
    TruncatedAscii { declared: usize, found: usize },
    #[error("line {line}: {message}")]
    AsciiValue { line: usize, message: String },
    #[error("the data ends inside element \"{0}\"")]
    TruncatedElement(String),
    #[error("a compressed PLY must be binary, not ascii")]
    CompressedAscii,
    #[error("a compressed PLY needs a \"chunk\" element")]
    NoChunkElement,
    #[error("{chunks} chunks for {splats} splats: a compressed PLY has one chunk per 256 splats")]
    ChunkCount { chunks: usize, splats: usize },
    #[error("the sh element has {rows} rows for {splats} splats")]
    ShRows { rows: usize, splats: usize },
    #[error("invalid Gaussian set: {0}")]
    Invalid(String),
}

impl PlyError {
    pub(crate) fn new(path: &Path, problem: impl Into<PlyProblem>) -> Self {
        Self { path: path.to_path_buf(), problem: problem.into() }
    }
}

#[cfg(test)]
mod tests;
