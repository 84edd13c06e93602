//! Checks a PyTorch zip checkpoint before candle reads it. candle's unpickler
//! allocates what a string's length prefix says, and its tensor reader what a
//! shape says, before reading a byte; a damaged file could claim gigabytes
//! (the `pt_checkpoint` fuzz target found a 1.5 kB file asking for 4 GB). Each
//! such claim is checked here against the bytes the file holds.

use std::io::Read;
use std::path::Path;

/// The largest `data.pkl` read (official checkpoints hold a few hundred kB).
const MAX_PICKLE: u64 = 256 << 20;

/// Why a checkpoint was refused before candle read it.
#[derive(Debug, thiserror::Error)]
pub enum PtCheckError {
    #[error("not a readable zip archive ({0})")]
    Zip(String),
    #[error("{name} is {size} bytes: more than the {MAX_PICKLE} a checkpoint's pickle may have")]
    PickleSize { name: String, size: u64 },
    #[error("{name}: a string at byte {at} claims {len} bytes, more than the pickle holds")]
    PickleString { name: String, at: usize, len: u64 },
    #[error("tensor {tensor}: its shape needs {needed} bytes, its record {record} holds {found}")]
    TensorSize { tensor: String, record: String, needed: u128, found: u64 },
    #[error("tensor {tensor}: no record {record} in the archive")]
    MissingRecord { tensor: String, record: String },
}

/// Checks every length the pickles and tensor shapes of `path` claim.
pub fn check_pt(path: &Path) -> Result<(), PtCheckError> {
    let file = std::fs::File::open(path).map_err(|e| PtCheckError::Zip(e.to_string()))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| PtCheckError::Zip(e.to_string()))?;
    let names: Vec<String> = zip
        .file_names()
        .map(|n| n.map(|n| n.into_owned()))
        .collect::<Result<_, _>>()
        .map_err(|e| PtCheckError::Zip(e.to_string()))?;
    for name in names.iter().filter(|n| n.ends_with("data.pkl")) {
        let entry = zip.by_name(name).map_err(|e| PtCheckError::Zip(e.to_string()))?;
        if entry.size() > MAX_PICKLE {
            return Err(PtCheckError::PickleSize { name: name.clone(), size: entry.size() });
        }
        let mut bytes = Vec::new();
        entry.take(MAX_PICKLE).read_to_end(&mut bytes).map_err(|e| PtCheckError::Zip(e.to_string()))?;
        check_pickle(name, &bytes)?;
    }
    // The strings are safe now: let candle find the tensors, then check their shapes.
    for key in [None, Some("model")] {
        let Ok(infos) = candle_core::pickle::read_pth_tensor_info(path, false, key) else { continue };
        for info in infos {
            let found = zip
                .by_name(&info.path)
                .map(|e| e.size())
                .map_err(|_| PtCheckError::MissingRecord { tensor: info.name.clone(), record: info.path.clone() })?;
            let elements = info.layout.dims().iter().try_fold(1u128, |n, &d| n.checked_mul(d as u128));
            let needed = elements
                .and_then(|n| n.checked_add(info.layout.start_offset() as u128))
                .and_then(|n| n.checked_mul(info.dtype.size_in_bytes() as u128))
                .unwrap_or(u128::MAX);
            if needed > u128::from(found) {
                return Err(PtCheckError::TensorSize { tensor: info.name, record: info.path, needed, found });
            }
        }
    }
    Ok(())
}

/// Walks the opcodes candle's unpickler knows, with their argument sizes,
/// and checks each string's length against what follows it. An opcode it
/// does not know ends the walk: candle refuses the file there itself.
fn check_pickle(name: &str, b: &[u8]) -> Result<(), PtCheckError> {
    let mut at = 0usize;
    while at < b.len() {
        let op = b[at];
        at += 1;
        let arg = match op {
            b'.' => return Ok(()),
            0x80 | b'K' | b'h' | b'q' => 1,
            b'M' => 2,
            b'J' | b'j' | b'r' => 4,
            b'G' => 8,
            0x8a => 1 + b.get(at).copied().unwrap_or(0) as usize,
            b'X' => {
                let len = b.get(at..at + 4).map_or(0, |l| u32::from_le_bytes([l[0], l[1], l[2], l[3]]) as u64);
                if len > (b.len().saturating_sub(at + 4)) as u64 {
                    return Err(PtCheckError::PickleString { name: name.into(), at: at - 1, len });
                }
                4 + len as usize
            }
            b'c' => {
                // Module and class names, each up to a newline.
                let mut end = at;
                for _ in 0..2 {
                    end += b[end.min(b.len())..].iter().position(|&c| c == b'\n').map_or(b.len(), |p| p + 1);
                }
                end - at
            }
            b')' | b'R' | b'(' | b't' | b'Q' | 0x85 | 0x86 | 0x87 | 0x88 | 0x89 | b'N' | b's' | b'u' | b'}' | b'd'
            | b'b' | 0x81 | b']' | b'a' | b'e' => 0,
            _ => return Ok(()),
        };
        at = at.saturating_add(arg);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_longer_than_the_pickle_is_refused() {
        let mut p = vec![0x80, 2, b'X'];
        p.extend(0xfe00_0000u32.to_le_bytes());
        p.extend(b"abc.");
        assert!(matches!(check_pickle("data.pkl", &p), Err(PtCheckError::PickleString { len: 0xfe00_0000, .. })));
        let mut ok = vec![0x80, 2, b'X'];
        ok.extend(3u32.to_le_bytes());
        ok.extend(b"abc.");
        check_pickle("data.pkl", &ok).unwrap();
    }

    /// The fuzz target's find: a checkpoint whose pickle asks candle for 4 GB.
    #[test]
    fn the_fuzzed_checkpoint_is_refused_without_allocating() {
        let dir = std::env::temp_dir().join(format!("ttt-ptcheck-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("huge-string.pt");
        std::fs::write(&p, include_bytes!("../../../fuzz/regressions/pt_checkpoint/huge-string.pt")).unwrap();
        let Err(e) = crate::StateDict::load(&p, &candle_core::Device::Cpu) else { panic!("the damaged file loaded") };
        let e = e.to_string();
        assert!(e.contains("huge-string.pt") && e.contains("claims"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
