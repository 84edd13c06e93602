//! bf16 GEMM on Intel AMX tile units, for the bf16 Newton-Schulz mode.
//!
//! `C (f32) = A (bf16) @ B (bf16)`: inputs are rounded to bfloat16 (round to nearest
//! even), products accumulate in float32 inside the tiles, as PyTorch's bf16 matmul on
//! this CPU does. Rust stable has no AMX intrinsics, so the tile instructions are inline
//! assembly. Where the CPU lacks AMX-BF16 or the kernel refuses the tile state, the same
//! function runs the float32 GEMM on the rounded inputs (same values up to summation order).
//!
//! Layout: A is packed row-major `[Mp, Kp]` (M and K padded to 32), B into "VNNI" pair
//! rows `[Kp/2][Np][2]` (rows 2p and 2p+1 interleaved), so a B tile is 16 pair rows of
//! 64 bytes at a stride of 4 Np bytes. The micro-kernel holds a 32x32 block of C in four tiles (tmm0-3), two A
//! tiles (tmm4-5) and two B tiles (tmm6-7), four TDPBF16PS per K step of 32.

use std::sync::atomic::{AtomicU8, Ordering};

use rayon::prelude::*;

use crate::matmul::{copy_to, gemm, Mat, MatMut, Threads};

/// The nearest bfloat16 (ties to even) of `x`, as its 16 bits.
#[inline(always)]
pub fn bf16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let rounded = (b.wrapping_add(0x7fff + ((b >> 16) & 1))) >> 16;
    // A NaN stays a (quiet) NaN instead of rounding into infinity; branch-free so that
    // the conversion loops vectorise.
    let nan = (b & 0x7fff_ffff) > 0x7f80_0000;
    (if nan { (b >> 16) | 0x40 } else { rounded }) as u16
}

/// `x` rounded to bfloat16 and back.
#[inline(always)]
pub fn round_bf16(x: f32) -> f32 {
    f32::from_bits((bf16_bits(x) as u32) << 16)
}

/// Rounds every value of `x` to bfloat16 in place.
pub fn round_bf16_slice(x: &mut [f32]) {
    x.par_chunks_mut(1 << 14).for_each(|c| c.iter_mut().for_each(|v| *v = round_bf16(*v)));
}

const UNKNOWN: u8 = 0;
const YES: u8 = 1;
const NO: u8 = 2;
static STATE: AtomicU8 = AtomicU8::new(UNKNOWN);
static ALLOWED: AtomicU8 = AtomicU8::new(YES);

/// True when bf16 products run on AMX tiles: the CPU has AMX-TILE and AMX-BF16 and the
/// kernel granted this process the tile state (Linux `arch_prctl(ARCH_REQ_XCOMP_PERM)`).
pub fn available() -> bool {
    if ALLOWED.load(Ordering::Relaxed) != YES {
        return false;
    }
    match STATE.load(Ordering::Relaxed) {
        YES => true,
        NO => false,
        _ => {
            let ok = detect();
            STATE.store(if ok { YES } else { NO }, Ordering::Relaxed);
            ok
        }
    }
}

/// Turns the AMX path off (or back on) for the process: tests and benchmarks of the fallback.
pub fn set_allowed(allowed: bool) {
    ALLOWED.store(if allowed { YES } else { NO }, Ordering::Relaxed);
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
#[allow(unsafe_code)]
fn detect() -> bool {
    // CPUID leaf 7: EDX bit 22 AMX-BF16, bit 24 AMX-TILE.
    let leaf = std::arch::x86_64::__cpuid_count(7, 0);
    if leaf.edx & (1 << 22) == 0 || leaf.edx & (1 << 24) == 0 {
        return false;
    }
    const SYS_ARCH_PRCTL: usize = 158;
    const ARCH_REQ_XCOMP_PERM: usize = 0x1023;
    const XFEATURE_XTILEDATA: usize = 18;
    let ret: isize;
    // SAFETY: arch_prctl only changes this process's permitted XSAVE features.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL as isize => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack)
        );
    }
    ret == 0
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

fn pad32(n: usize) -> usize {
    n.div_ceil(32) * 32
}

/// A packed, padded bf16 copy of `a` `[Mp, Kp]`.
fn pack_a(a: Mat<'_>, mp: usize, kp: usize) -> Vec<u16> {
    let mut out = vec![0u16; mp * kp];
    let k = a.cols();
    out.par_chunks_mut(kp).enumerate().take(a.rows()).for_each(|(i, row)| match a.row(i) {
        Some(src) => to_bf16(src, &mut row[..k]),
        None => row[..k].iter_mut().enumerate().for_each(|(j, o)| *o = bf16_bits(a.get(i, j))),
    });
    out
}

dispatch! {
    /// Rounds a slice to bf16 bits.
    fn to_bf16(src: &[f32], out: &mut [u16]) {
        for (o, &v) in out.iter_mut().zip(src) {
            *o = bf16_bits(v);
        }
    }
}

dispatch! {
    /// One 32-column block of VNNI pair rows from a row-major `data` (row stride `rs`,
    /// `k` rows, columns `j0..j0 + width`): `blk[64p + 2c + h] = bf16(data[2p + h][j0 + c])`.
    fn interleave_block(data: &[f32], rs: usize, k: usize, j0: usize, width: usize, blk: &mut [u16]) {
        for p in 0..k / 2 {
            let r0 = &data[2 * p * rs + j0..2 * p * rs + j0 + width];
            let r1 = &data[(2 * p + 1) * rs + j0..(2 * p + 1) * rs + j0 + width];
            let out = &mut blk[p * 64..p * 64 + 2 * width];
            for c in 0..width {
                out[2 * c] = bf16_bits(r0[c]);
                out[2 * c + 1] = bf16_bits(r1[c]);
            }
        }
        if k % 2 == 1 {
            let p = k / 2;
            let r0 = &data[2 * p * rs + j0..2 * p * rs + j0 + width];
            for c in 0..width {
                blk[p * 64 + 2 * c] = bf16_bits(r0[c]);
            }
        }
    }
}

/// `b` `[K, N]` packed per 32-column block into VNNI pair rows: `[Np/32][Kp/2][32][2]`
/// (rows 2p and 2p+1 interleaved), so a K step of a block is 2 KiB in one piece and each
/// of its two tiles is 16 pair rows of 64 bytes at a stride of 128.
fn pack_b(b: Mat<'_>, kp: usize, np: usize) -> Vec<u16> {
    let (k, n) = (b.rows(), b.cols());
    let block = kp / 2 * 64;
    let mut out = vec![0u16; kp * np];
    let zeros = [0f32; 32];
    let columns = b.t();
    out.par_chunks_mut(block).enumerate().for_each(|(q, blk)| {
        let (j0, j1) = (q * 32, (q * 32 + 32).min(n));
        if j0 >= n {
            return;
        }
        if b.cs == 1 {
            // Rows of b contiguous: two row pieces give one pair row of the block.
            interleave_block(b.data, b.rs, k, j0, j1 - j0, blk);
        } else if columns.row(0).is_some() {
            // Columns contiguous (b is a transposed row-major matrix, as X^T in X X^T):
            // column j's values 2p, 2p+1 are adjacent.
            for j in j0..j1 {
                let col = columns.row(j).unwrap_or(&zeros);
                let c = j - j0;
                for (p, pair) in col.chunks(2).enumerate() {
                    blk[p * 64 + 2 * c] = bf16_bits(pair[0]);
                    if let Some(&v) = pair.get(1) {
                        blk[p * 64 + 2 * c + 1] = bf16_bits(v);
                    }
                }
            }
        } else {
            for p in 0..k.div_ceil(2) {
                for j in j0..j1 {
                    blk[p * 64 + 2 * (j - j0)] = bf16_bits(b.get(2 * p, j));
                    if 2 * p + 1 < k {
                        blk[p * 64 + 2 * (j - j0) + 1] = bf16_bits(b.get(2 * p + 1, j));
                    }
                }
            }
        }
    });
    out
}

#[repr(C, align(64))]
struct TileConfig([u8; 64]);

/// Palette 1, eight tiles of 16 rows x 64 bytes.
fn tile_config() -> TileConfig {
    let mut c = [0u8; 64];
    c[0] = 1;
    for t in 0..8 {
        c[16 + 2 * t] = 64;
        c[48 + t] = 16;
    }
    TileConfig(c)
}

/// Rows of C `[32 s, Np]` (s whole strips, the first at strip index `first`) from the
/// packed A rows and all of packed B. Columns are walked in panels whose B part
/// (`Kp x nb` bf16) fits in L2, every strip of the group visiting one panel before the
/// next, with the whole K inside each 32x32 block of C (no reloads). With `upper`, blocks
/// left of the strip's diagonal are skipped (a symmetric product's lower half).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
fn strips(a: &[u16], kp: usize, bp: &[u16], np: usize, c: &mut [f32], first: usize, upper: bool) {
    use std::arch::asm;
    let count = c.len() / (32 * np);
    assert!(
        a.len() >= count * 32 * kp
            && bp.len() >= kp * np
            && c.len() == count * 32 * np
            && kp.is_multiple_of(32)
            && np.is_multiple_of(32)
    );
    let panel = ((L2_PANEL_BYTES / (2 * kp)) / 32 * 32).clamp(32, np);
    let cfg = tile_config();
    let lda = (kp * 2) as isize;
    let ldc = (np * 4) as isize;
    let b_stride: isize = 128;
    let block = kp / 2 * 64;
    // SAFETY: the tile state was granted (checked by `available` before any call); every
    // tile load reads 16 rows of 64 bytes inside `a` (rows 0-31 of strip r, columns
    // s*32..s*32+32 < kp) or inside `bp` (block q < np/32, pair rows s*16..s*16+16 < kp/2,
    // 128 bytes each), and every store of C writes 16 rows of 16 floats inside `c` (rows
    // 32r..32r+32, columns < np), as the asserts above guarantee; the tiles are released
    // before returning.
    unsafe {
        asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack));
        for n0 in (0..np).step_by(panel) {
            let n1 = (n0 + panel).min(np);
            for r in 0..count {
                let a_strip = a.as_ptr().add(r * 32 * kp);
                let c_strip = c.as_mut_ptr().add(r * 32 * np);
                let start = if upper { n0.max((first + r) * 32) } else { n0 };
                for q in start / 32..n1 / 32 {
                    let b_block = bp.as_ptr().add(q * block);
                    asm!("tilezero tmm0", "tilezero tmm1", "tilezero tmm2", "tilezero tmm3", options(nostack));
                    for s in 0..kp / 32 {
                        let a0 = a_strip.add(s * 32);
                        let a1 = a_strip.add(16 * kp + s * 32);
                        let b0 = b_block.add(s * 16 * 64);
                        asm!(
                            "tileloadd tmm4, [{a0} + {lda}*1]",
                            "tileloadd tmm6, [{b0} + {bs}*1]",
                            "tileloadd tmm7, [{b1} + {bs}*1]",
                            "tdpbf16ps tmm0, tmm4, tmm6",
                            "tileloadd tmm5, [{a1} + {lda}*1]",
                            "tdpbf16ps tmm1, tmm4, tmm7",
                            "tdpbf16ps tmm2, tmm5, tmm6",
                            "tdpbf16ps tmm3, tmm5, tmm7",
                            a0 = in(reg) a0,
                            a1 = in(reg) a1,
                            b0 = in(reg) b0,
                            b1 = in(reg) b0.add(32),
                            lda = in(reg) lda,
                            bs = in(reg) b_stride,
                            options(nostack)
                        );
                    }
                    let c0 = c_strip.add(q * 32);
                    let c1 = c_strip.add(16 * np + q * 32);
                    asm!(
                        "tilestored [{c0} + {ldc}*1], tmm0",
                        "tilestored [{c0x} + {ldc}*1], tmm1",
                        "tilestored [{c1} + {ldc}*1], tmm2",
                        "tilestored [{c1x} + {ldc}*1], tmm3",
                        c0 = in(reg) c0,
                        c0x = in(reg) c0.add(16),
                        c1 = in(reg) c1,
                        c1x = in(reg) c1.add(16),
                        ldc = in(reg) ldc,
                        options(nostack)
                    );
                }
            }
        }
        asm!("tilerelease", options(nostack));
    }
}

/// Bytes of B's K panel kept in L2 (2 MiB per core here; half of it for B).
const L2_PANEL_BYTES: usize = 1 << 20;

#[cfg(not(target_arch = "x86_64"))]
fn strips(_: &[u16], _: usize, _: &[u16], _: usize, _: &mut [f32], _: usize, _: bool) {
    unreachable!("AMX is x86-64 only; `available` is false elsewhere")
}

/// `dst = bf16(a) @ bf16(b)` with float32 accumulation: on AMX tiles when
/// [`available`], else the float32 GEMM of the rounded inputs.
pub fn gemm_bf16(dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>) {
    product(dst, a, b, false);
}

/// `dst = bf16(x) @ bf16(x)^T` (symmetric): on AMX, x is packed once (its VNNI pairs are
/// its own packed rows, transposed as 32-bit pairs) and only the blocks on and above the
/// diagonal are computed, the rest mirrored.
pub fn gemm_bf16_xxt(dst: MatMut<'_>, x: Mat<'_>) {
    product(dst, x, x.t(), true);
}

/// VNNI pair blocks of `x^T` from `x`'s packed rows `[Mp, Kp]`: block q, pair row p,
/// column c is the 32-bit pair at row 32q + c, columns 2p, 2p+1 of the packed rows.
fn pack_b_transposed_rows(ap: &[u16], mp: usize, kp: usize) -> Vec<u16> {
    let block = kp / 2 * 64;
    let mut out = vec![0u16; mp * kp];
    out.par_chunks_mut(block).enumerate().for_each(|(q, blk)| {
        for c in 0..32 {
            let row = &ap[(q * 32 + c) * kp..(q * 32 + c + 1) * kp];
            for (p, pair) in row.chunks_exact(2).enumerate() {
                blk[p * 64 + 2 * c] = pair[0];
                blk[p * 64 + 2 * c + 1] = pair[1];
            }
        }
    });
    out
}

fn product(dst: MatMut<'_>, a: Mat<'_>, b: Mat<'_>, symmetric: bool) {
    let (m, k, n) = (a.rows(), a.cols(), b.cols());
    assert_eq!(b.rows(), k, "gemm_bf16: a is {m}x{k} but b is {}x{n}", b.rows());
    if !available() || m == 0 || n == 0 || k == 0 {
        let round = |x: Mat<'_>| -> Vec<f32> {
            let mut v = vec![0f32; x.rows() * x.cols()];
            copy_to(x, &mut v);
            round_bf16_slice(&mut v);
            v
        };
        let (ar, br) = (round(a), round(b));
        gemm(dst, Mat::new(&ar, m, k), Mat::new(&br, k, n), None, 1.0, Threads::Auto);
        return;
    }
    // The fallback above is counted by `gemm`; the tile path here (the whole product, even
    // where `symmetric` mirrors half of it: the count is of the mathematical product).
    crate::flops::count(m, n, k);
    let (mp, kp, np) = (pad32(m), pad32(k), pad32(n));
    let ap = pack_a(a, mp, kp);
    // With `symmetric` (only from `gemm_bf16_xxt`) b is a^T: its pairs are a's packed rows.
    let bp = if symmetric { pack_b_transposed_rows(&ap, mp, kp) } else { pack_b(b, kp, np) };
    // Groups of strips, a few per thread; with `symmetric` the later strips have less work
    // (fewer blocks right of the diagonal), so the groups are smaller for balance.
    let n_strips = mp / 32;
    let per = if symmetric { 4 } else { 2 };
    let group = n_strips.div_ceil(per * rayon::current_num_threads()).max(1);
    let run = |c: &mut [f32]| {
        c.par_chunks_mut(group * 32 * np)
            .zip(ap.par_chunks(group * 32 * kp))
            .enumerate()
            .for_each(|(g, (c, a))| strips(a, kp, &bp, np, c, g * group, symmetric));
    };
    let mut dst = dst;
    let direct = dst.cs == 1 && dst.rs == np && mp == m && dst.data.len() >= m * np;
    let mut cp = Vec::new();
    if direct {
        // C lands straight in dst (its rows are already a multiple of 32 wide).
        run(&mut dst.data[..m * np]);
    } else {
        cp = vec![0f32; mp * np];
        run(&mut cp);
        for i in 0..m {
            dst.set_row(i, &cp[i * np..i * np + n]);
        }
    }
    if symmetric {
        // Mirror the strict lower part from the computed upper blocks: entries (i, j) with
        // j below row i's strip start were skipped.
        for i in 0..m {
            let strip_start = i / 32 * 32;
            for j in 0..strip_start.min(n) {
                let v = if direct { dst.data[j * np + i] } else { cp[j * np + i] };
                dst.set(i, j, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| (((i as u32).wrapping_mul(2654435761).wrapping_add(seed) >> 9) % 2001) as f32 / 1000.0 - 1.0)
            .collect()
    }

    #[test]
    fn rounding_is_to_nearest_even() {
        assert_eq!(round_bf16(1.0), 1.0);
        // 1 + 2^-8 is halfway between bf16 neighbours 1 and 1 + 2^-7: ties to even (1).
        assert_eq!(round_bf16(1.0 + 1.0 / 256.0), 1.0);
        assert_eq!(round_bf16(1.0 + 3.0 / 256.0), 1.0 + 2.0 / 128.0);
        assert_eq!(round_bf16(-2.5e-3), -0.002_502_441_4);
        assert!(round_bf16(f32::NAN).is_nan());
    }

    #[test]
    fn tiles_and_fallback_agree_with_the_rounded_product() {
        // Odd sizes exercise every padding edge; aligned ones the direct store into dst;
        // b row-major, b as a transposed view (X^T), b as a column block of a wider matrix.
        for (m, k, n) in [(45, 70, 37), (64, 96, 32), (33, 64, 64)] {
            let a = values(m * k, 1);
            let b = values(k * n, 2);
            let bt = values(k * n, 3); // [n, k]: its transpose is the operand
            let wide = values(k * 2 * n, 4);
            let views = [Mat::new(&b, k, n), Mat::new(&bt, n, k).t(), Mat::new(&wide, k, 2 * n).block(0, k, n, n)];
            for bv in views {
                let want: Vec<f64> = (0..m * n)
                    .map(|ij| {
                        let (i, j) = (ij / n, ij % n);
                        (0..k).map(|p| round_bf16(a[i * k + p]) as f64 * round_bf16(bv.get(p, j)) as f64).sum()
                    })
                    .collect();
                for allowed in [true, false] {
                    set_allowed(allowed);
                    let mut c = vec![f32::NAN; m * n];
                    gemm_bf16(MatMut::new(&mut c, m, n), Mat::new(&a, m, k), bv);
                    for i in 0..m * n {
                        assert!(
                            (c[i] as f64 - want[i]).abs() < 1e-4,
                            "{m}x{k}x{n} amx {allowed}: {i}: {} vs {}",
                            c[i],
                            want[i]
                        );
                    }
                }
            }
        }
        // A symmetric product computed from its upper blocks (tiles, then the fallback).
        for (m, allowed) in [(40, true), (96, true), (96, false)] {
            set_allowed(allowed);
            let x = values(m * 70, 5);
            let xv = Mat::new(&x, m, 70);
            let mut full = vec![0f32; m * m];
            let mut sym = vec![f32::NAN; m * m];
            gemm_bf16(MatMut::new(&mut full, m, m), xv, xv.t());
            gemm_bf16_xxt(MatMut::new(&mut sym, m, m), xv);
            for i in 0..m * m {
                assert!((full[i] - sym[i]).abs() < 1e-4, "symmetric {m}: {i}: {} vs {}", sym[i], full[i]);
            }
        }
        set_allowed(true);
        println!("AMX available here: {}", available());
    }
}
