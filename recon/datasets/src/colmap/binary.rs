//! COLMAP's binary model files (little-endian; layout as COLMAP writes it).

use std::path::Path;

use super::{check_params, point, CameraModel, ColmapCamera, ColmapImage};
use crate::{DatasetError, ScenePoint};

/// A cursor over the bytes that names the file and offset when it runs out.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DatasetError> {
        if self.bytes.len() - self.pos < n {
            return Err(DatasetError::malformed(
                self.path,
                format!("truncated at byte {} while reading {what}", self.pos),
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u64(&mut self, what: &str) -> Result<u64, DatasetError> {
        Ok(u64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }
    fn i32(&mut self, what: &str) -> Result<i32, DatasetError> {
        Ok(i32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }
    fn u32(&mut self, what: &str) -> Result<u32, DatasetError> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().expect("4 bytes")))
    }
    fn f64(&mut self, what: &str) -> Result<f64, DatasetError> {
        Ok(f64::from_le_bytes(self.take(8, what)?.try_into().expect("8 bytes")))
    }
    fn f64s<const N: usize>(&mut self, what: &str) -> Result<[f64; N], DatasetError> {
        let mut out = [0.0; N];
        for o in &mut out {
            *o = self.f64(what)?;
        }
        Ok(out)
    }
    /// A count that must fit in what is left of the file at `min_bytes` per item.
    fn count(&mut self, what: &str, min_bytes: usize) -> Result<usize, DatasetError> {
        let n = self.u64(what)?;
        let left = (self.bytes.len() - self.pos) as u64;
        if n.saturating_mul(min_bytes as u64) > left {
            return Err(DatasetError::malformed(
                self.path,
                format!("{what} says {n} but the file is too short for that"),
            ));
        }
        Ok(n as usize)
    }
    fn finish(&self) -> Result<(), DatasetError> {
        if self.pos != self.bytes.len() {
            return Err(DatasetError::malformed(
                self.path,
                format!("{} unexpected bytes after the last record", self.bytes.len() - self.pos),
            ));
        }
        Ok(())
    }
}

/// `cameras.bin`: count, then (id i32, model i32, width u64, height u64, params f64 x n).
pub fn parse_cameras(bytes: &[u8], path: &Path) -> Result<Vec<ColmapCamera>, DatasetError> {
    let mut r = Reader { bytes, pos: 0, path };
    let n = r.count("the camera count", 24)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let id = r.u32("a camera id")?;
        let model_id = r.i32("a camera model")?;
        let model = CameraModel::from_id(model_id)
            .ok_or_else(|| DatasetError::malformed(path, format!("camera {id}: unknown model id {model_id}")))?;
        let width = r.u64("a camera width")?;
        let height = r.u64("a camera height")?;
        let params = (0..model.param_count()).map(|_| r.f64("camera parameters")).collect::<Result<Vec<_>, _>>()?;
        check_params(model, &params).map_err(|m| DatasetError::malformed(path, format!("camera {id}: {m}")))?;
        out.push(ColmapCamera { id, model, width, height, params });
    }
    r.finish()?;
    Ok(out)
}

/// `images.bin`: count, then (id, qvec, tvec, camera id, name\0, 2D points (x, y, point id)).
pub fn parse_images(bytes: &[u8], path: &Path) -> Result<Vec<ColmapImage>, DatasetError> {
    let mut r = Reader { bytes, pos: 0, path };
    let n = r.count("the image count", 64)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let id = r.u32("an image id")?;
        let qvec = r.f64s::<4>("a rotation")?;
        let tvec = r.f64s::<3>("a translation")?;
        let camera_id = r.u32("a camera id")?;
        let rest = &r.bytes[r.pos..];
        let end = rest
            .iter()
            .position(|&b| b == 0)
            .ok_or_else(|| DatasetError::malformed(path, format!("image {id}: name is not terminated")))?;
        let name = String::from_utf8(rest[..end].to_vec())
            .map_err(|_| DatasetError::malformed(path, format!("image {id}: name is not UTF-8")))?;
        r.pos += end + 1;
        let points = r.count("a 2D point count", 24)?;
        r.take(points * 24, "2D points")?;
        out.push(ColmapImage { id, qvec, tvec, camera_id, name });
    }
    r.finish()?;
    Ok(out)
}

/// `points3D.bin`: count, then (id u64, xyz f64 x 3, rgb u8 x 3, error f64, track (image i32, idx i32) x n).
pub fn parse_points(bytes: &[u8], path: &Path) -> Result<Vec<ScenePoint>, DatasetError> {
    let mut r = Reader { bytes, pos: 0, path };
    let n = r.count("the point count", 51)?;
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        r.u64("a point id")?;
        let xyz = r.f64s::<3>("a point position")?;
        let rgb = r.take(3, "a point colour")?;
        r.f64("a point error")?;
        let track = r.count("a track length", 8)?;
        r.take(track * 8, "a track")?;
        out.push(point(xyz, [rgb[0], rgb[1], rgb[2]]));
    }
    r.finish()?;
    Ok(out)
}
