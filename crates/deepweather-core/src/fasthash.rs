//! A fixed, fast hasher for the simulation's integer-keyed maps (the crack stage's spatial
//! hash and voxel → point map): the multiply–rotate hash of rustc's FxHasher. It is not
//! DoS-resistant, which does not matter for keys the simulation makes itself, and it has no
//! random seed, so maps built the same way iterate the same way in every process.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// FxHasher: `h = (h.rotl(5) ^ word) · K` per machine word.
#[derive(Clone, Copy, Default)]
pub struct FxHasher {
    hash: u64,
}

const K: u64 = 0xf135_7aea_2e62_a9c5;

impl FxHasher {
    #[inline]
    fn add(&mut self, word: u64) {
        self.hash = (self.hash.rotate_left(5) ^ word).wrapping_mul(K);
    }
}

impl Hasher for FxHasher {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut w = [0u8; 8];
            w[..chunk.len()].copy_from_slice(chunk);
            self.add(u64::from_le_bytes(w));
        }
    }
    #[inline]
    fn write_u32(&mut self, i: u32) {
        self.add(i as u64);
    }
    #[inline]
    fn write_i32(&mut self, i: i32) {
        self.add(i as u32 as u64);
    }
    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.add(i);
    }
    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.add(i as u64);
    }
    #[inline]
    fn finish(&self) -> u64 {
        // The top bits pick the bucket group in hashbrown; fold them down too.
        self.hash.rotate_left(26)
    }
}

/// A `HashMap` with [`FxHasher`].
pub type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<FxHasher>>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_keys_hash_equal_and_nearby_keys_spread() {
        use std::hash::BuildHasher;
        let b = BuildHasherDefault::<FxHasher>::default();
        let h = |k: (i32, i32, i32)| b.hash_one(k);
        assert_eq!(h((1, 2, 3)), h((1, 2, 3)));
        let mut seen = std::collections::HashSet::new();
        for x in -8..8 {
            for y in -8..8 {
                for z in -8..8 {
                    seen.insert(h((x, y, z)) & 0xFFF);
                }
            }
        }
        assert!(
            seen.len() > 2500,
            "{} distinct low-bit buckets of 4096",
            seen.len()
        );
    }

    #[test]
    fn a_fast_map_works_as_a_map() {
        let mut m: FastMap<u32, u32> = FastMap::default();
        for i in 0..10_000 {
            m.insert(i * 7, i);
        }
        assert_eq!(m.len(), 10_000);
        assert_eq!(m.get(&(700)), Some(&100));
        assert_eq!(m.get(&1), None);
    }
}
