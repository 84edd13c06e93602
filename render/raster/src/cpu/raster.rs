//! Tile binning and front-to-back compositing (gsplat `rasterize_to_pixels`, classic mode).

use rayon::prelude::*;

use crate::consts::{ALPHA_MAX, ALPHA_MIN, TILE, T_MIN};
use crate::cpu::ProjectedSplat;
use crate::Image;

/// The tile rectangle `[x0, x1) x [y0, y1)` a splat touches (gsplat `isect_tiles`).
pub(crate) fn tile_rect(s: &ProjectedSplat, tiles_x: u32, tiles_y: u32) -> (u32, u32, u32, u32) {
    let t = TILE as f32;
    let (rx, ry) = (s.radius[0] / t, s.radius[1] / t);
    let (x, y) = (s.mean[0] / t, s.mean[1] / t);
    let lo = |v: f32, r: f32, n: u32| ((v - r).floor().max(0.0) as u32).min(n);
    let hi = |v: f32, r: f32, n: u32| ((v + r).ceil().max(0.0) as u32).min(n);
    (lo(x, rx, tiles_x), hi(x, rx, tiles_x), lo(y, ry, tiles_y), hi(y, ry, tiles_y))
}

/// The splat-tile intersections sorted by (tile, depth) and where each tile's run starts.
pub(crate) struct TileBins {
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// (tile << 32 | depth bits, splat index), sorted.
    pub isect: Vec<(u64, u32)>,
    /// `isect[starts[t]..starts[t + 1]]` is tile t's front-to-back list.
    pub starts: Vec<usize>,
}

impl TileBins {
    /// Bins splats into 16x16 tiles; the splat index breaks depth ties so the order is deterministic.
    pub fn new(splats: &[Option<ProjectedSplat>], width: u32, height: u32) -> Self {
        let tiles_x = width.div_ceil(TILE);
        let tiles_y = height.div_ceil(TILE);
        let n_tiles = (tiles_x * tiles_y) as usize;
        let mut isect: Vec<(u64, u32)> = splats
            .par_iter()
            .enumerate()
            .flat_map_iter(|(i, s)| {
                let s = s.as_ref();
                let (x0, x1, y0, y1) = s.map(|s| tile_rect(s, tiles_x, tiles_y)).unwrap_or((0, 0, 0, 0));
                let depth_bits = s.map(|s| s.depth.to_bits()).unwrap_or(0) as u64;
                (y0..y1).flat_map(move |ty| {
                    (x0..x1).map(move |tx| (((ty * tiles_x + tx) as u64) << 32 | depth_bits, i as u32))
                })
            })
            .collect();
        isect.par_sort_unstable();
        let mut starts = vec![0usize; n_tiles + 1];
        for &(key, _) in &isect {
            starts[(key >> 32) as usize + 1] += 1;
        }
        for t in 0..n_tiles {
            starts[t + 1] += starts[t];
        }
        Self { tiles_x, tiles_y, isect, starts }
    }

    pub fn n_tiles(&self) -> usize {
        (self.tiles_x * self.tiles_y) as usize
    }

    /// Pixel origin of tile `t`.
    pub fn origin(&self, t: usize) -> (u32, u32) {
        ((t as u32 % self.tiles_x) * TILE, (t as u32 / self.tiles_x) * TILE)
    }

    /// Splat indices of tile `t`, front to back.
    pub fn list(&self, t: usize) -> impl Iterator<Item = usize> + '_ {
        self.isect[self.starts[t]..self.starts[t + 1]].iter().map(|&(_, i)| i as usize)
    }
}

/// A tile's contributions in walk order (splats front to back, each over its pixels), as
/// parallel columns: 9 bytes each. The transmittance before each one is not kept: the
/// backward recomputes it with the forward's own products, bit for bit.
#[derive(Default)]
pub(crate) struct Contributions {
    /// Pixel in the tile (row-major, 16 x 16).
    pub pixel: Vec<u8>,
    /// Splat, as an index into the tile's list.
    pub splat: Vec<u32>,
    pub alpha: Vec<f32>,
}

const _: () = assert!(TILE * TILE <= 256, "a tile's pixel index must fit a u8");

impl Contributions {
    fn push(&mut self, pixel: usize, splat: usize, alpha: f32) {
        self.pixel.push(pixel as u8);
        self.splat.push(splat as u32);
        self.alpha.push(alpha);
    }

    pub fn len(&self) -> usize {
        self.alpha.len()
    }
}

/// One tile's forward walk as the backward needs it.
pub(crate) struct TileWalk {
    /// The tile's splats, front to back.
    pub list: Vec<ProjectedSplat>,
    pub contribs: Contributions,
    /// Each pixel's transmittance after the last contribution.
    pub t_final: Vec<f32>,
}

impl TileWalk {
    /// Walks tile `t` of `bins` without compositing colour (the backward's own walk).
    pub fn of(list: Vec<ProjectedSplat>, bins: &TileBins, t: usize, width: u32, height: u32) -> Self {
        let (ox, oy) = bins.origin(t);
        let mut contribs = Contributions::default();
        let t_final = walk_tile(&list, ox, oy, width, height, |l, s, alpha, _| contribs.push(l, s, alpha));
        Self { list, contribs, t_final }
    }
}

/// A forward's compositing kept for its backward: the tile bins and every tile's walk.
pub(crate) struct Composited {
    pub bins: TileBins,
    pub tiles: Vec<TileWalk>,
}

/// Contributions a kept compositing may hold (9 bytes each, so 576 MiB); past it the
/// record is dropped and the backward walks the tiles again.
const MAX_KEPT_CONTRIBUTIONS: usize = 1 << 26;

/// Composites projected splats into an image of `width` x `height` over `background`.
pub fn rasterize(splats: &[Option<ProjectedSplat>], width: u32, height: u32, background: [f32; 3]) -> Image {
    composite(splats, width, height, background, false).0
}

/// `rasterize`, keeping the compositing for the backward (`None` past the size limit).
pub(crate) fn rasterize_kept(
    splats: &[Option<ProjectedSplat>],
    width: u32,
    height: u32,
    background: [f32; 3],
) -> (Image, Option<Composited>) {
    composite(splats, width, height, background, true)
}

fn composite(
    splats: &[Option<ProjectedSplat>],
    width: u32,
    height: u32,
    background: [f32; 3],
    keep: bool,
) -> (Image, Option<Composited>) {
    let bins = TileBins::new(splats, width, height);
    let tiles: Vec<(TileOut, TileWalk)> = (0..bins.n_tiles())
        .into_par_iter()
        .map(|t| {
            let list: Vec<ProjectedSplat> = bins.list(t).filter_map(|i| splats[i]).collect();
            let (ox, oy) = bins.origin(t);
            let (out, contribs) = if keep {
                composite_tile::<true>(&list, ox, oy, width, height)
            } else {
                composite_tile::<false>(&list, ox, oy, width, height)
            };
            (out, TileWalk { list: if keep { list } else { Vec::new() }, contribs, t_final: Vec::new() })
        })
        .collect();

    let n = (width * height) as usize;
    let mut img = Image { width, height, rgb: vec![[0.0; 3]; n], alpha: vec![0.0; n], depth: vec![0.0; n] };
    for (t, (tile, _)) in tiles.iter().enumerate() {
        let (ox, oy) = bins.origin(t);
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
    let kept = tiles.iter().map(|(_, w)| w.contribs.len()).sum::<usize>();
    let composited = (keep && kept <= MAX_KEPT_CONTRIBUTIONS).then(|| Composited {
        bins,
        tiles: tiles.into_iter().map(|(tile, walk)| TileWalk { t_final: tile.transmittance, ..walk }).collect(),
    });
    (img, composited)
}

struct TileOut {
    color: Vec<[f32; 3]>,
    transmittance: Vec<f32>,
    depth: Vec<f32>,
}

/// Front-to-back compositing of one tile's depth-sorted splats (and, with `KEEP`, its
/// contributions in walk order; a constant, so the plain forward has no trace of it).
fn composite_tile<const KEEP: bool>(
    list: &[ProjectedSplat],
    ox: u32,
    oy: u32,
    width: u32,
    height: u32,
) -> (TileOut, Contributions) {
    let m = (TILE * TILE) as usize;
    let mut color = vec![[0.0f32; 3]; m];
    let mut depth = vec![0.0f32; m];
    let mut contribs = Contributions::default();
    let transmittance = walk_tile(list, ox, oy, width, height, |l, s, alpha, tr| {
        let vis = alpha * tr;
        for ch in 0..3 {
            color[l][ch] += list[s].color[ch] * vis;
        }
        depth[l] += list[s].depth * vis;
        if KEEP {
            contribs.push(l, s, alpha);
        }
    });
    (TileOut { color, transmittance, depth }, contribs)
}

/// Walks one tile's depth-sorted splats front to back, calling
/// `visit(pixel, splat, alpha, transmittance before)` for every contribution
/// gsplat's classic loop makes, and returns each pixel's final transmittance.
///
/// Splat-major: each splat visits only the pixels of the tile inside its
/// alpha >= 1/255 box (plus a pixel of margin), so large splats cost what
/// they cover, not the whole tile. Every pixel still sees the splats in depth
/// order with the same tests as gsplat's per-pixel loop, so the result is the same.
pub(crate) fn walk_tile(
    list: &[ProjectedSplat],
    ox: u32,
    oy: u32,
    width: u32,
    height: u32,
    mut visit: impl FnMut(usize, usize, f32, f32),
) -> Vec<f32> {
    let t = TILE as usize;
    let m = t * t;
    let mut transmittance = vec![1.0f32; m];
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
    for (si, s) in list.iter().enumerate() {
        if remaining == 0 {
            break;
        }
        // The splat's pixel box (`ProjectedSplat::pixels`) in the tile's local pixels.
        let [bx0, bx1, by0, by1] = s.pixels;
        let local = |v: i32, o: u32, n: usize| (v - o as i32).clamp(0, n as i32) as usize;
        let (x0, x1) = (local(bx0, ox, t), local(bx1, ox, w_in));
        let (y0, y1) = (local(by0, oy, t), local(by1, oy, h_in));
        // alpha < 1/255 exactly where sigma > ln(255 opacity): past that level (with a margin
        // far above float rounding) the pixel is skipped without its exponential; at or
        // below it the exact test decides, so the image is unchanged.
        let sigma_cut = s.sigma_cut;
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
                if sigma > sigma_cut {
                    continue;
                }
                let alpha = ALPHA_MAX.min(s.opacity * (-sigma).exp());
                if sigma < 0.0 || alpha < ALPHA_MIN {
                    continue;
                }
                let tr = transmittance[l];
                let next_t = tr * (1.0 - alpha);
                if next_t <= T_MIN {
                    done[l] = true;
                    remaining -= 1;
                    continue;
                }
                visit(l, si, alpha, tr);
                transmittance[l] = next_t;
            }
        }
    }
    transmittance
}
