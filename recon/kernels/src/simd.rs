//! Run-time choice of the SIMD level: each kernel body is compiled once per level
//! (AVX-512, AVX2+FMA, the baseline) by [`dispatch!`], and the best one the CPU has runs.
//! The bodies are plain loops written so that LLVM vectorises them (independent lanes,
//! fixed-width accumulators), so one source serves every level.

use std::sync::atomic::{AtomicU8, Ordering};

/// A SIMD level the kernels are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// x86-64 baseline (SSE2), or any other architecture.
    Baseline = 1,
    /// AVX2 with FMA.
    Avx2 = 2,
    /// AVX-512 F/BW/DQ/VL.
    Avx512 = 3,
}

static CAP: AtomicU8 = AtomicU8::new(u8::MAX);

fn detected() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512dq")
            && std::is_x86_feature_detected!("avx512vl")
        {
            return Level::Avx512;
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// The level kernels run at: what the CPU has, capped by [`cap_level`].
pub fn level() -> Level {
    let cap = CAP.load(Ordering::Relaxed);
    let d = detected();
    match cap {
        1 => Level::Baseline,
        2 => d.min(Level::Avx2),
        _ => d,
    }
}

/// Caps the level for the whole process (tests of the fallbacks, benchmarks).
pub fn cap_level(cap: Level) {
    CAP.store(cap as u8, Ordering::Relaxed);
}

/// `dispatch! { pub fn name(args) -> R { body } }` defines `name`, whose body is compiled
/// for AVX-512, for AVX2+FMA and for the baseline, and runs the best the CPU supports.
macro_rules! dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[allow(unsafe_code)]
                #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? $body
                #[allow(unsafe_code)]
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? $body
                match $crate::simd::level() {
                    // SAFETY: the level is only this high when the CPU reports these features.
                    #[allow(unsafe_code)]
                    $crate::simd::Level::Avx512 => return unsafe { v4($($arg),*) },
                    #[allow(unsafe_code)]
                    $crate::simd::Level::Avx2 => return unsafe { v3($($arg),*) },
                    $crate::simd::Level::Baseline => {}
                }
            }
            $body
        }
    };
}

/// Sum of a slice with 16 independent lanes (vectorisable; the order differs from a
/// sequential sum by rounding only).
#[inline(always)]
pub(crate) fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let mut chunks = x.chunks_exact(16);
    for c in &mut chunks {
        for i in 0..16 {
            acc[i] += c[i];
        }
    }
    let mut s = 0.0;
    for &v in chunks.remainder() {
        s += v;
    }
    fold(acc) + s
}

/// Sum of squares with 16 lanes.
#[inline(always)]
pub(crate) fn sum_sq(x: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let mut chunks = x.chunks_exact(16);
    for c in &mut chunks {
        for i in 0..16 {
            acc[i] += c[i] * c[i];
        }
    }
    let mut s = 0.0;
    for &v in chunks.remainder() {
        s += v * v;
    }
    fold(acc) + s
}

/// Maximum with 16 lanes (NaN-free input assumed; a NaN propagates as the max's choice).
#[inline(always)]
pub(crate) fn max(x: &[f32]) -> f32 {
    let mut acc = [f32::NEG_INFINITY; 16];
    let mut chunks = x.chunks_exact(16);
    for c in &mut chunks {
        for i in 0..16 {
            acc[i] = acc[i].max(c[i]);
        }
    }
    let mut m = f32::NEG_INFINITY;
    for &v in chunks.remainder() {
        m = m.max(v);
    }
    acc.iter().fold(m, |a, &b| a.max(b))
}

#[inline(always)]
fn fold(acc: [f32; 16]) -> f32 {
    // Pairwise, as a tree of vector halves would.
    let mut a = acc;
    let mut w = 8;
    while w > 0 {
        for i in 0..w {
            a[i] += a[i + w];
        }
        w /= 2;
    }
    a[0]
}
