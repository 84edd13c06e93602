//! Rendering to an image in memory (for `ttt-studio render --backend gpu` and tests).

use ttt_scene::{Camera, GaussianSet};

use super::{GpuContext, GpuError, SplatRenderer};
use ttt_raster::{Image, RenderSettings};

/// Renders `set` from `camera` on the context's device and reads the result back.
pub fn render_offscreen(
    ctx: &GpuContext,
    set: &GaussianSet,
    camera: &Camera,
    settings: &RenderSettings,
) -> Result<Image, GpuError> {
    let mut renderer = SplatRenderer::new(&ctx.device, None);
    renderer.set_scene(&ctx.device, set)?;
    let mut encoder = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("offscreen") });
    renderer.prepare(&ctx.device, &ctx.queue, &mut encoder, camera, settings);
    let accum = renderer.accum_texture().expect("prepare creates the accumulation texture");
    let (w, h) = (camera.width, camera.height);
    let texel = accum.format().block_copy_size(None).unwrap_or(16);
    let row = (w * texel).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let readback = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("readback"),
        size: (row * h) as u64,
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
        mapped_at_creation: false,
    });
    encoder.copy_texture_to_buffer(
        accum.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &readback,
            layout: wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(row), rows_per_image: Some(h) },
        },
        wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
    );
    ctx.queue.submit([encoder.finish()]);
    let data = map_read(ctx, &readback)?;
    let n = (w * h) as usize;
    let mut img = Image { width: w, height: h, rgb: vec![[0.0; 3]; n], alpha: vec![0.0; n], depth: Vec::new() };
    let bg = settings.background;
    for y in 0..h as usize {
        for x in 0..w as usize {
            let at = y * row as usize + x * texel as usize;
            let px = decode_texel(&data[at..at + texel as usize]);
            let p = y * w as usize + x;
            img.alpha[p] = px[3];
            img.rgb[p] = [0, 1, 2].map(|c| px[c] + (1.0 - px[3]) * bg[c]);
        }
    }
    Ok(img)
}

/// Waits for the device and maps `buffer` (MAP_READ, its copy submitted) for reading.
pub(crate) fn map_read(ctx: &GpuContext, buffer: &wgpu::Buffer) -> Result<wgpu::BufferView, GpuError> {
    let slice = buffer.slice(..);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    ctx.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Readback(e.to_string()))?;
    rx.recv().map_err(|e| GpuError::Readback(e.to_string()))?.map_err(|e| GpuError::Readback(e.to_string()))?;
    slice.get_mapped_range().map_err(|e| GpuError::Readback(e.to_string()))
}

/// Decodes one Rgba32Float or Rgba16Float texel.
fn decode_texel(b: &[u8]) -> [f32; 4] {
    if b.len() == 16 {
        [0, 1, 2, 3].map(|c| f32::from_le_bytes([b[4 * c], b[4 * c + 1], b[4 * c + 2], b[4 * c + 3]]))
    } else {
        [0, 1, 2, 3].map(|c| f16_to_f32(u16::from_le_bytes([b[2 * c], b[2 * c + 1]])))
    }
}

/// IEEE half to single precision.
fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f32;
    sign * match exp {
        0 => frac * 2f32.powi(-24),
        31 => {
            if frac == 0.0 {
                f32::INFINITY
            } else {
                f32::NAN
            }
        }
        e => (1.0 + frac / 1024.0) * 2f32.powi(e - 15),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn half_decoding() {
        assert_eq!(super::f16_to_f32(0x3c00), 1.0);
        assert_eq!(super::f16_to_f32(0xc000), -2.0);
        assert_eq!(super::f16_to_f32(0x3800), 0.5);
        assert_eq!(super::f16_to_f32(0x0000), 0.0);
    }
}
