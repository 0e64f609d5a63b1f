//! A bit mask as the set of its set bits' indices: the lanes of a vector, the directions of
//! a voxel's springs, the neighbours of a block.

/// The indices of the set bits of `mask` (32 or 64 bits), ascending.
#[inline(always)]
pub fn ones(mask: impl Into<u64>) -> Ones {
    Ones(mask.into())
}

/// The iterator of [`ones`].
#[derive(Clone, Copy, Debug)]
pub struct Ones(u64);

impl Iterator for Ones {
    type Item = usize;

    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        if self.0 == 0 {
            return None;
        }
        let i = self.0.trailing_zeros() as usize;
        self.0 &= self.0 - 1;
        Some(i)
    }

    #[inline]
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.0.count_ones() as usize;
        (n, Some(n))
    }
}

impl ExactSizeIterator for Ones {}

/// A set of the ids below a bound, one bit each.
pub struct BitSet {
    words: Vec<u64>,
}

impl BitSet {
    /// The empty set of ids below `n`.
    pub fn new(n: usize) -> BitSet {
        BitSet {
            words: vec![0; n.div_ceil(64)],
        }
    }

    /// Adds `i`; whether it was not in the set.
    #[inline]
    pub fn insert(&mut self, i: usize) -> bool {
        let (w, bit) = (&mut self.words[i / 64], 1u64 << (i % 64));
        let new = *w & bit == 0;
        *w |= bit;
        new
    }

    /// The ids in the set, ascending.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.words
            .iter()
            .enumerate()
            .flat_map(|(i, &w)| ones(w).map(move |b| 64 * i + b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_set_bits_ascending() {
        assert_eq!(ones(0u32).count(), 0);
        assert_eq!(ones(0b1011_0001u32).collect::<Vec<_>>(), [0, 4, 5, 7]);
        assert_eq!(ones(1u32 << 31).collect::<Vec<_>>(), [31]);
        assert!(ones(u32::MAX).eq(0..32));
        assert!(ones(u64::MAX).eq(0..64));
        assert_eq!(ones(1u64 << 63 | 1 << 40).collect::<Vec<_>>(), [40, 63]);
        assert_eq!(ones(0x00f0_0f00u32).len(), 8);
    }

    #[test]
    fn a_bit_set_holds_each_id_once_and_gives_them_ascending() {
        let mut set = BitSet::new(130);
        let added: Vec<bool> = [129, 0, 64, 63, 0, 129, 5]
            .iter()
            .map(|&i| set.insert(i))
            .collect();
        assert_eq!(added, [true, true, true, true, false, false, true]);
        assert_eq!(set.iter().collect::<Vec<_>>(), [0, 5, 63, 64, 129]);
        assert_eq!(BitSet::new(0).iter().count(), 0);
    }
}
