//! PLY header parsing.

use super::PlyProblem;

/// How the element data is encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Decodes one value from the start of `b` (which holds at least `size()` bytes).
    pub fn decode(self, b: &[u8], big_endian: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big_endian {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }
}

/// A property of an element: a scalar or a list.
#[derive(Clone, Debug, PartialEq)]
pub struct PlyProperty {
    pub name: String,
    pub ty: ScalarType,
    /// For list properties, the type of the length prefix.
    pub list_len: Option<ScalarType>,
}

/// An element declaration.
#[derive(Clone, Debug, PartialEq)]
pub struct PlyElement {
    pub name: String,
    pub count: usize,
    pub properties: Vec<PlyProperty>,
}

impl PlyElement {
    /// Bytes per record in binary encodings, if it has no list property.
    pub fn fixed_stride(&self) -> Option<usize> {
        self.properties.iter().map(|p| if p.list_len.is_some() { None } else { Some(p.ty.size()) }).sum()
    }
}

/// A parsed header and where the data starts.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    pub encoding: Encoding,
    pub elements: Vec<PlyElement>,
    /// Byte offset of the first data byte.
    pub data_start: usize,
    /// Number of header lines (so ascii errors can give file line numbers).
    pub header_lines: usize,
}

/// Parses the header at the start of `bytes`.
pub fn parse_header(bytes: &[u8]) -> Result<Header, PlyProblem> {
    if bytes.is_empty() {
        return Err(PlyProblem::Empty);
    }
    if !(bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n")) {
        return Err(PlyProblem::NotPly);
    }
    let mut pos = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    loop {
        let Some(len) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(PlyProblem::NoEndHeader);
        };
        let raw = &bytes[pos..pos + len];
        pos += len + 1;
        line_no += 1;
        let err = |message: String| PlyProblem::Header { line: line_no, message };
        let line = std::str::from_utf8(raw).map_err(|_| err("not valid text".into()))?.trim_end_matches('\r');
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["ply"] if line_no == 1 => {}
            ["format", fmt, version] => {
                if *version != "1.0" {
                    return Err(err(format!("unsupported PLY version {version}")));
                }
                encoding = Some(match *fmt {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittleEndian,
                    "binary_big_endian" => Encoding::BinaryBigEndian,
                    other => return Err(err(format!("unknown format \"{other}\""))),
                });
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => {
                let count = count.parse().map_err(|_| err(format!("element count \"{count}\" is not a number")))?;
                elements.push(PlyElement { name: name.to_string(), count, properties: Vec::new() });
            }
            ["property", "list", len_ty, ty, name] => {
                let el = elements.last_mut().ok_or_else(|| err("property before any element".into()))?;
                let list_len = ScalarType::parse(len_ty).ok_or_else(|| err(format!("unknown type \"{len_ty}\"")))?;
                let ty = ScalarType::parse(ty).ok_or_else(|| err(format!("unknown type \"{ty}\"")))?;
                el.properties.push(PlyProperty { name: name.to_string(), ty, list_len: Some(list_len) });
            }
            ["property", ty, name] => {
                let el = elements.last_mut().ok_or_else(|| err("property before any element".into()))?;
                let ty = ScalarType::parse(ty).ok_or_else(|| err(format!("unknown type \"{ty}\"")))?;
                el.properties.push(PlyProperty { name: name.to_string(), ty, list_len: None });
            }
            ["end_header"] => break,
            _ => return Err(err(format!("cannot understand \"{line}\""))),
        }
    }
    let encoding = encoding.ok_or(PlyProblem::Header { line: 2, message: "no format line".into() })?;
    Ok(Header { encoding, elements, data_start: pos, header_lines: line_no })
}
