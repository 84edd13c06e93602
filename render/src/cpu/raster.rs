//! Tile binning and front-to-back compositing (gsplat `rasterize_to_pixels`, classic mode).

use rayon::prelude::*;

use crate::consts::{ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
use crate::cpu::ProjectedSplat;
use crate::Image;

/// The tile rectangle `[x0, x1) x [y0, y1)` a splat touches (gsplat `isect_tiles`).
pub(crate) fn tile_rect(s: &ProjectedSplat, tiles_x: u32, tiles_y: u32) -> (u32, u32, u32, u32) {
    let t = TILE as f32;
    let r = s.radius / t;
    let (x, y) = (s.mean[0] / t, s.mean[1] / t);
    let lo = |v: f32, n: u32| ((v - r).floor().max(0.0) as u32).min(n);
    let hi = |v: f32, n: u32| ((v + r).ceil().max(0.0) as u32).min(n);
    (lo(x, tiles_x), hi(x, tiles_x), lo(y, tiles_y), hi(y, tiles_y))
}

/// Composites projected splats into an image of `width` x `height` over `background`.
pub fn rasterize(splats: &[Option<ProjectedSplat>], width: u32, height: u32, background: [f32; 3]) -> Image {
    let tiles_x = width.div_ceil(TILE);
    let tiles_y = height.div_ceil(TILE);
    let n_tiles = (tiles_x * tiles_y) as usize;

    // Bin: one (tile, depth) key per splat-tile intersection, sorted; the
    // splat index breaks depth ties so the order is deterministic.
    let mut isect: Vec<(u64, u32)> = splats
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, s)| {
            let s = s.as_ref();
            let (x0, x1, y0, y1) = s.map(|s| tile_rect(s, tiles_x, tiles_y)).unwrap_or((0, 0, 0, 0));
            let depth_bits = s.map(|s| s.depth.to_bits()).unwrap_or(0) as u64;
            (y0..y1).flat_map(move |ty| (x0..x1).map(move |tx| (((ty * tiles_x + tx) as u64) << 32 | depth_bits, i as u32)))
        })
        .collect();
    isect.par_sort_unstable();

    // Start of each tile's run in the sorted list.
    let mut starts = vec![0usize; n_tiles + 1];
    for &(key, _) in &isect {
        starts[(key >> 32) as usize + 1] += 1;
    }
    for t in 0..n_tiles {
        starts[t + 1] += starts[t];
    }

    let tiles: Vec<TileOut> = (0..n_tiles)
        .into_par_iter()
        .map(|t| {
            let list: Vec<ProjectedSplat> =
                isect[starts[t]..starts[t + 1]].iter().filter_map(|&(_, i)| splats[i as usize]).collect();
            composite_tile(&list, (t as u32 % tiles_x) * TILE, (t as u32 / tiles_x) * TILE, width, height)
        })
        .collect();

    let n = (width * height) as usize;
    let mut img = Image { width, height, rgb: vec![[0.0; 3]; n], alpha: vec![0.0; n], depth: vec![0.0; n] };
    for (t, tile) in tiles.iter().enumerate() {
        let (ox, oy) = ((t as u32 % tiles_x) * TILE, (t as u32 / tiles_x) * TILE);
        for ly in 0..TILE {
            for lx in 0..TILE {
                let (x, y) = (ox + lx, oy + ly);
                if x >= width || y >= height {
                    continue;
                }
                let l = (ly * TILE + lx) as usize;
                let p = (y * width + x) as usize;
                let tr = tile.transmittance[l];
                img.rgb[p] = [0, 1, 2].map(|c| tile.color[l][c] + tr * background[c]);
                img.alpha[p] = 1.0 - tr;
                img.depth[p] = if tr < 1.0 { tile.depth[l] / (1.0 - tr) } else { 0.0 };
            }
        }
    }
    img
}

struct TileOut {
    color: Vec<[f32; 3]>,
    transmittance: Vec<f32>,
    depth: Vec<f32>,
}

/// Front-to-back compositing of one tile's depth-sorted splats.
///
/// Splat-major: each splat visits only the pixels of the tile inside its
/// alpha >= 1/255 box (plus a pixel of margin), so large splats cost what
/// they cover, not the whole tile. Every pixel still sees the splats in depth
/// order with the same tests as gsplat's per-pixel loop, so the result is the same.
fn composite_tile(list: &[ProjectedSplat], ox: u32, oy: u32, width: u32, height: u32) -> TileOut {
    let t = TILE as usize;
    let m = t * t;
    let mut out = TileOut { color: vec![[0.0; 3]; m], transmittance: vec![1.0; m], depth: vec![0.0; m] };
    let mut done = vec![false; m];
    // Pixels outside the image count as done.
    let (w_in, h_in) = ((width - ox).min(TILE) as usize, (height - oy).min(TILE) as usize);
    for ly in 0..t {
        for lx in 0..t {
            done[ly * t + lx] = lx >= w_in || ly >= h_in;
        }
    }
    let mut remaining = w_in * h_in;
    let (fx0, fy0) = (ox as f32, oy as f32);
    for s in list {
        if remaining == 0 {
            break;
        }
        // Local pixel range whose centres can lie inside the extent box.
        let lo = |c: f32, e: f32, o: f32| ((c - e - 0.5 - o).floor().max(0.0) as usize).min(t);
        let hi = |c: f32, e: f32, o: f32, n: usize| (((c + e - 0.5 - o).ceil() + 1.0).max(0.0) as usize).min(n);
        let (x0, x1) = (lo(s.mean[0], s.extent[0], fx0), hi(s.mean[0], s.extent[0], fx0, w_in));
        let (y0, y1) = (lo(s.mean[1], s.extent[1], fy0), hi(s.mean[1], s.extent[1], fy0, h_in));
        for ly in y0..y1 {
            let py = fy0 + ly as f32 + 0.5;
            let dy = s.mean[1] - py;
            if dy.abs() > s.extent[1] {
                continue;
            }
            for lx in x0..x1 {
                let l = ly * t + lx;
                if done[l] {
                    continue;
                }
                let dx = s.mean[0] - (fx0 + lx as f32 + 0.5);
                if dx.abs() > s.extent[0] {
                    continue;
                }
                let sigma = 0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) + s.conic[1] * dx * dy;
                let alpha = ALPHA_MAX.min(s.opacity * (-sigma).exp());
                if sigma < 0.0 || alpha < ALPHA_MIN {
                    continue;
                }
                let tr = out.transmittance[l];
                let next_t = tr * (1.0 - alpha);
                if next_t <= T_MIN {
                    done[l] = true;
                    remaining -= 1;
                    continue;
                }
                let vis = alpha * tr;
                let c = &mut out.color[l];
                for ch in 0..3 {
                    c[ch] += s.color[ch] * vis;
                }
                out.depth[l] += s.depth * vis;
                out.transmittance[l] = next_t;
            }
        }
    }
    out
}
