//! Descriptor matching: two nearest neighbours by Hamming distance, Lowe's ratio
//! test, and a cross-check that keeps only mutual best matches.

use rayon::prelude::*;

use crate::features::Features;

/// How matches are filtered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchOptions {
    /// Keep a match when its distance is below this fraction of the second-best one.
    pub ratio: f32,
    /// Never keep a match further apart than this many of the 256 bits.
    pub max_distance: u32,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self { ratio: 0.8, max_distance: 80 }
    }
}

fn hamming(a: &[u128; 2], b: &[u128; 2]) -> u32 {
    (a[0] ^ b[0]).count_ones() + (a[1] ^ b[1]).count_ones()
}

/// For every descriptor of `a`, its nearest and second-nearest distances in `b` and the nearest's index.
fn two_nearest(a: &[[u128; 2]], b: &[[u128; 2]]) -> Vec<(usize, u32, u32)> {
    a.par_iter()
        .map(|da| {
            let (mut best, mut d1, mut d2) = (usize::MAX, u32::MAX, u32::MAX);
            for (j, db) in b.iter().enumerate() {
                let d = hamming(da, db);
                if d < d1 {
                    (d2, d1, best) = (d1, d, j);
                } else if d < d2 {
                    d2 = d;
                }
            }
            (best, d1, d2)
        })
        .collect()
}

/// Matches `(index in a, index in b)` that pass the ratio test and are mutual nearest neighbours.
pub fn match_features(a: &Features, b: &Features, opts: &MatchOptions) -> Vec<(usize, usize)> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let ab = two_nearest(&a.descriptors, &b.descriptors);
    let ba = two_nearest(&b.descriptors, &a.descriptors);
    ab.iter()
        .enumerate()
        .filter(|(i, &(j, d1, d2))| {
            let ratio_ok = d2 == u32::MAX || (d1 as f32) < opts.ratio * d2 as f32;
            j != usize::MAX && d1 <= opts.max_distance && ratio_ok && ba[j].0 == *i
        })
        .map(|(i, &(j, _, _))| (i, j))
        .collect()
}
