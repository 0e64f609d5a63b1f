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
}
