//! A 64-bit digest of the whole simulation state, for determinism checks.

use rayon::prelude::*;

use crate::rng::mix64;

/// Folds a slice of 32-bit words into a digest, in fixed-size chunks combined in order, so
/// the result does not depend on the thread count.
pub fn words(seed: u64, data: &[u32]) -> u64 {
    const CHUNK: usize = 1 << 16;
    let parts: Vec<u64> = data
        .par_chunks(CHUNK)
        .map(|c| {
            let mut h = 0x243F_6A88_85A3_08D3u64;
            for pair in c.chunks(2) {
                let w = pair[0] as u64 | ((*pair.get(1).unwrap_or(&0) as u64) << 32);
                h = mix64(h ^ w);
            }
            h
        })
        .collect();
    parts
        .iter()
        .fold(mix64(seed ^ data.len() as u64), |h, &p| mix64(h ^ p))
}

/// Digest of bytes.
pub fn bytes(seed: u64, data: &[u8]) -> u64 {
    let words_: Vec<u32> = data
        .chunks(4)
        .map(|c| {
            let mut b = [0u8; 4];
            b[..c.len()].copy_from_slice(c);
            u32::from_le_bytes(b)
        })
        .collect();
    words(seed ^ 0x5bd1e995, &words_) ^ data.len() as u64
}

/// Digest of f32 values by their bit patterns.
pub fn floats(seed: u64, data: &[f32]) -> u64 {
    let w: Vec<u32> = data.par_iter().map(|f| f.to_bits()).collect();
    words(seed, &w)
}
