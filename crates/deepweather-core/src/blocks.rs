//! The solver's block grid: the lattice cut into 8×8×8-cell blocks, the unit of activity of
//! the springs stage (DESIGN §10, docs/PERFORMANCE.md "Solver kernel").
//!
//! A block is active when a voxel in it, or one within a spring's reach of it in a
//! neighbouring block, changed: it moved by more than the tolerance in the last sweep, its
//! growth changed, a spring of it broke. Active blocks are swept whole, cell by cell in
//! lattice order, so the solver's memory traffic is a few dense streams instead of gathers
//! through a sorted voxel list, and keeping the active set costs one mask per block instead
//! of a sort per sweep.
//!
//! A change at a cell marks its own block and, when the cell lies on a face, edge or corner
//! of its block, the blocks across it (the 18-neighbourhood reaches one cell out). The marks
//! of a block are a 27-bit mask over its neighbour blocks, bit `(dx+1) + 3(dy+1) + 9(dz+1)`.

use crate::lattice::Lattice;

/// Cells per block edge.
pub const BLOCK: usize = 8;

/// The block grid of a lattice, with the marks gathered for the next sweep.
#[derive(Clone, Debug, Default)]
pub struct BlockGrid {
    pub nbx: usize,
    pub nby: usize,
    pub nbz: usize,
    /// Pending marks per block: the neighbour blocks to activate.
    pending: Vec<u32>,
    /// Blocks with a non-zero pending mask.
    dirty: Vec<u32>,
    /// Dedupe stamps for [`BlockGrid::take_active`].
    stamp: Vec<u32>,
    epoch: u32,
    /// The 27 marks a cell can set, by its position in its block along each axis
    /// (0: first cell, 1: inside, 2: last cell, 3: both, for a one-cell block).
    near: Vec<u32>,
}

/// Position class of local coordinate `l` in a block of `n` cells along one axis.
#[inline]
fn class(l: usize, n: usize) -> usize {
    (l == 0) as usize | (((l + 1) == n) as usize) << 1
}

impl BlockGrid {
    /// The block grid of `lattice`, with no marks.
    pub fn new(lattice: &Lattice) -> BlockGrid {
        let nbx = lattice.nx.div_ceil(BLOCK);
        let nby = lattice.ny.div_ceil(BLOCK);
        let nbz = lattice.nk().div_ceil(BLOCK);
        let n = nbx * nby * nbz;
        let mut near = vec![0u32; 64];
        for (i, m) in near.iter_mut().enumerate() {
            let axes = [i & 3, (i >> 2) & 3, (i >> 4) & 3];
            let reach = |c: usize| -> Vec<i32> {
                let mut d = vec![0];
                if c & 1 != 0 {
                    d.push(-1);
                }
                if c & 2 != 0 {
                    d.push(1);
                }
                d
            };
            for dz in reach(axes[2]) {
                for dy in reach(axes[1]) {
                    for dx in reach(axes[0]) {
                        *m |= 1 << ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1));
                    }
                }
            }
        }
        BlockGrid {
            nbx,
            nby,
            nbz,
            pending: vec![0; n],
            dirty: Vec::new(),
            stamp: vec![0; n],
            epoch: 0,
            near,
        }
    }

    /// Number of blocks.
    pub fn len(&self) -> usize {
        self.nbx * self.nby * self.nbz
    }

    /// Whether the grid has no blocks.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Whether this grid was made for `lattice`.
    pub fn fits(&self, lattice: &Lattice) -> bool {
        self.nbx == lattice.nx.div_ceil(BLOCK)
            && self.nby == lattice.ny.div_ceil(BLOCK)
            && self.nbz == lattice.nk().div_ceil(BLOCK)
    }

    /// Block index of block coordinates.
    #[inline]
    pub fn index(&self, bx: usize, by: usize, bz: usize) -> usize {
        bx + self.nbx * (by + self.nby * bz)
    }

    /// Block coordinates of block `b`.
    #[inline]
    pub fn coords(&self, b: usize) -> (usize, usize, usize) {
        (
            b % self.nbx,
            (b / self.nbx) % self.nby,
            b / (self.nbx * self.nby),
        )
    }

    /// The marks a change at cell `(ix, iy, kz)` sets on its block (see the module doc).
    #[inline]
    pub fn near_mask(&self, (ix, iy, kz): (usize, usize, usize)) -> u32 {
        let c = class(ix % BLOCK, BLOCK)
            | class(iy % BLOCK, BLOCK) << 2
            | class(kz % BLOCK, BLOCK) << 4;
        self.near[c]
    }

    /// The block of cell `(ix, iy, kz)`.
    #[inline]
    pub fn block_of(&self, (ix, iy, kz): (usize, usize, usize)) -> usize {
        self.index(ix / BLOCK, iy / BLOCK, kz / BLOCK)
    }

    /// Marks block `b` with `mask`.
    #[inline]
    pub fn mark(&mut self, b: usize, mask: u32) {
        if mask == 0 {
            return;
        }
        if self.pending[b] == 0 {
            self.dirty.push(b as u32);
        }
        self.pending[b] |= mask;
    }

    /// Marks a change at cell `(ix, iy, kz)`.
    #[inline]
    pub fn mark_cell(&mut self, at: (usize, usize, usize)) {
        let (b, m) = (self.block_of(at), self.near_mask(at));
        self.mark(b, m);
    }

    /// Marks every block.
    pub fn mark_all(&mut self) {
        for b in 0..self.len() {
            self.mark(b, 1 << 13);
        }
    }

    /// The blocks the pending marks activate, ascending, and clears the marks.
    pub fn take_active(&mut self) -> Vec<u32> {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.stamp.iter_mut().for_each(|s| *s = 0);
            self.epoch = 1;
        }
        let mut out = Vec::with_capacity(self.dirty.len() * 2);
        let (nbx, nby, nbz) = (self.nbx as isize, self.nby as isize, self.nbz as isize);
        for &b in &self.dirty {
            let b = b as usize;
            let mut m = std::mem::take(&mut self.pending[b]);
            let (bx, by, bz) = self.coords(b);
            while m != 0 {
                let bit = m.trailing_zeros() as isize;
                m &= m - 1;
                let (x, y, z) = (
                    bx as isize + bit % 3 - 1,
                    by as isize + (bit / 3) % 3 - 1,
                    bz as isize + bit / 9 - 1,
                );
                if x < 0 || y < 0 || z < 0 || x >= nbx || y >= nby || z >= nbz {
                    continue;
                }
                let n = self.index(x as usize, y as usize, z as usize);
                if self.stamp[n] != self.epoch {
                    self.stamp[n] = self.epoch;
                    out.push(n as u32);
                }
            }
        }
        self.dirty.clear();
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;

    fn lattice(nx: usize, ny: usize, nz: usize) -> Lattice {
        Lattice::new(nx, ny, nz, 0, 0.01)
    }

    #[test]
    fn an_inner_cell_activates_only_its_block() {
        let mut g = BlockGrid::new(&lattice(24, 24, 24));
        g.mark_cell((11, 12, 13));
        assert_eq!(g.take_active(), vec![g.index(1, 1, 1) as u32]);
        assert!(g.take_active().is_empty(), "marks are cleared");
    }

    #[test]
    fn a_corner_cell_activates_the_blocks_it_touches() {
        let mut g = BlockGrid::new(&lattice(24, 24, 24));
        g.mark_cell((8, 15, 12));
        let mut want: Vec<u32> = [(0, 1, 1), (1, 1, 1), (0, 2, 1), (1, 2, 1)]
            .iter()
            .map(|&(x, y, z)| g.index(x, y, z) as u32)
            .collect();
        want.sort_unstable();
        assert_eq!(g.take_active(), want);
    }

    #[test]
    fn marks_at_the_lattice_edge_stay_inside_and_partial_blocks_count() {
        let mut g = BlockGrid::new(&lattice(20, 9, 3));
        assert_eq!((g.nbx, g.nby, g.nbz), (3, 2, 1));
        g.mark_cell((0, 0, 0));
        assert_eq!(g.take_active(), vec![0]);
        // x = 19 is inside its (partial) block; y = 8 is the first cell of block row 1.
        g.mark_cell((19, 8, 2));
        assert_eq!(
            g.take_active(),
            vec![g.index(2, 0, 0) as u32, g.index(2, 1, 0) as u32]
        );
        g.mark_all();
        assert_eq!(g.take_active().len(), g.len());
    }
}
