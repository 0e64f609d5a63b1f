//! The solver's block grid: the lattice cut into 8×8×8-cell blocks, the unit of work of the
//! springs stage (DESIGN §10, docs/PERFORMANCE.md "Solver kernel").
//!
//! A cell is *active* — its voxel is updated in the next sweep — when it lies within one
//! cell (3×3×3 box, a superset of the 18-neighbourhood) of a *source*: a voxel that moved by
//! more than the tolerance in the last sweep, whose growth changed or one of whose springs
//! broke. Sources are marked per cell ([`BlockGrid::mark_cell`], [`BlockGrid::mark_sources`]);
//! [`BlockGrid::take_active`] dilates them into the 512-bit cell masks of the blocks they
//! reach and returns the blocks with any active cell. Active blocks are swept whole in memory
//! (a copy of the block and a halo) but only their active cells are updated, so a thin active
//! shell does not pay for the whole of each block it touches.
//!
//! A block's mask is 8 words, one per z-plane of the block, bit `lx + 8·ly`.

use rayon::prelude::*;

use crate::lattice::Lattice;

/// Cells per block edge.
pub const BLOCK: usize = 8;

/// A 512-bit set of the cells of one block: word `lz`, bit `lx + 8·ly`.
pub type CellMask = [u64; BLOCK];

/// Every cell of a block.
pub const ALL_CELLS: CellMask = [u64::MAX; BLOCK];

/// Cells per edge of a block with its one-cell halo.
const FRAME: usize = BLOCK + 2;

/// The block grid of a lattice, with the sources and active cells of the next sweep.
#[derive(Clone, Debug, Default)]
pub struct BlockGrid {
    pub nbx: usize,
    pub nby: usize,
    pub nbz: usize,
    /// Source cells per block, not yet dilated.
    src: Vec<CellMask>,
    /// Blocks with a source.
    src_dirty: Vec<u32>,
    /// Active cells per block (valid for the blocks [`BlockGrid::take_active`] returned).
    cells: Vec<CellMask>,
    /// Blocks whose `cells` are not all zero.
    active: Vec<u32>,
    /// Whether the next [`BlockGrid::take_active`] makes every cell active.
    all: bool,
}

#[inline]
fn is_zero(m: &CellMask) -> bool {
    m.iter().all(|&w| w == 0)
}

impl BlockGrid {
    /// The block grid of `lattice`, with nothing marked.
    pub fn new(lattice: &Lattice) -> BlockGrid {
        let nbx = lattice.nx.div_ceil(BLOCK);
        let nby = lattice.ny.div_ceil(BLOCK);
        let nbz = lattice.nk().div_ceil(BLOCK);
        let n = nbx * nby * nbz;
        BlockGrid {
            nbx,
            nby,
            nbz,
            src: vec![[0; BLOCK]; n],
            src_dirty: Vec::new(),
            cells: vec![[0; BLOCK]; n],
            active: Vec::new(),
            all: false,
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

    /// The active cells of block `b` in this sweep.
    #[inline]
    pub fn cells(&self, b: usize) -> &CellMask {
        &self.cells[b]
    }

    /// Marks the cell `(ix, iy, kz)` as a source.
    #[inline]
    pub fn mark_cell(&mut self, (ix, iy, kz): (usize, usize, usize)) {
        let b = self.index(ix / BLOCK, iy / BLOCK, kz / BLOCK);
        if is_zero(&self.src[b]) {
            self.src_dirty.push(b as u32);
        }
        self.src[b][kz % BLOCK] |= 1 << (ix % BLOCK + BLOCK * (iy % BLOCK));
    }

    /// Marks the cells of `mask` in block `b` as sources.
    #[inline]
    pub fn mark_sources(&mut self, b: usize, mask: &CellMask) {
        if is_zero(mask) {
            return;
        }
        if is_zero(&self.src[b]) {
            self.src_dirty.push(b as u32);
        }
        for (s, m) in self.src[b].iter_mut().zip(mask) {
            *s |= m;
        }
    }

    /// Makes every cell of every block active in the next sweep (the first step).
    pub fn mark_all(&mut self) {
        self.all = true;
    }

    /// Forgets the active cells of the last sweep.
    fn clear_active(&mut self) {
        for &b in &self.active {
            self.cells[b as usize] = [0; BLOCK];
        }
        self.active.clear();
    }

    /// ORs `mask` into the active cells of block `(bx, by, bz)` (given as signed, skipped
    /// when outside the grid).
    fn activate(&mut self, (bx, by, bz): (isize, isize, isize), mask: &CellMask) {
        if bx < 0 || by < 0 || bz < 0 {
            return;
        }
        let (bx, by, bz) = (bx as usize, by as usize, bz as usize);
        if bx >= self.nbx || by >= self.nby || bz >= self.nbz || is_zero(mask) {
            return;
        }
        let b = self.index(bx, by, bz);
        if is_zero(&self.cells[b]) {
            self.active.push(b as u32);
        }
        for (c, m) in self.cells[b].iter_mut().zip(mask) {
            *c |= m;
        }
    }

    /// Dilates the sources into active cells, clears the sources, and returns the blocks with
    /// an active cell, ascending. The active cells of the previous call are forgotten.
    pub fn take_active(&mut self) -> Vec<u32> {
        let dirty = std::mem::take(&mut self.src_dirty);
        self.clear_active();
        if std::mem::take(&mut self.all) {
            for &b in &dirty {
                self.src[b as usize] = [0; BLOCK];
            }
            self.cells.iter_mut().for_each(|c| *c = ALL_CELLS);
            self.active = (0..self.len() as u32).collect();
            return self.active.clone();
        }
        // Dilation in parallel (a pure function of each block's sources), activation in
        // order; ORs commute and the list is sorted, so the result is the same either way.
        let src = &self.src;
        let parts: Vec<(u32, [CellMask; 27])> = dirty
            .par_iter()
            .with_min_len(16)
            .map(|&b| (b, dilate(&src[b as usize])))
            .collect();
        for (b, masks) in parts {
            self.src[b as usize] = [0; BLOCK];
            let (bx, by, bz) = self.coords(b as usize);
            for (i, m) in masks.iter().enumerate() {
                let (dx, dy, dz) = (i % 3, (i / 3) % 3, i / 9);
                self.activate(
                    (
                        bx as isize + dx as isize - 1,
                        by as isize + dy as isize - 1,
                        bz as isize + dz as isize - 1,
                    ),
                    m,
                );
            }
        }
        let mut out = self.active.clone();
        out.sort_unstable();
        out
    }
}

/// The cells within one cell (3×3×3) of the sources `src` of a block, split among the 27
/// blocks around it (index `dx + 3·dy + 9·dz`, each d = 0, 1, 2 for the block before, the
/// block itself, the block after).
fn dilate(src: &CellMask) -> [CellMask; 27] {
    // The dilation in a frame of the block and its halo: row (fy, fz) holds bits fx = 0..10
    // (fx = lx + 1).
    let mut frame = [0u16; FRAME * FRAME];
    for (lz, &word) in src.iter().enumerate() {
        for ly in 0..BLOCK {
            let row = ((word >> (BLOCK * ly)) & 0xFF) as u16;
            if row == 0 {
                continue;
            }
            let r = row << 1;
            let r = r | (r << 1) | (r >> 1);
            for fz in lz..lz + 3 {
                for fy in ly..ly + 3 {
                    frame[fy + FRAME * fz] |= r;
                }
            }
        }
    }
    // Along each axis the frame's first cell is the last of the block before, its last the
    // first of the block after.
    let part = |d: usize| match d {
        0 => (0usize, 1usize, BLOCK - 1),
        1 => (1, BLOCK, 0),
        _ => (FRAME - 1, 1, 0),
    };
    let mut out = [[0u64; BLOCK]; 27];
    for dz in 0..3 {
        let (fz0, nz, tz0) = part(dz);
        for dy in 0..3 {
            let (fy0, ny, ty0) = part(dy);
            for dx in 0..3 {
                let (fx0, nx, tx0) = part(dx);
                let xmask = (1u16 << nx) - 1;
                let m = &mut out[dx + 3 * dy + 9 * dz];
                for z in 0..nz {
                    for y in 0..ny {
                        let bits = (frame[fy0 + y + FRAME * (fz0 + z)] >> fx0) & xmask;
                        m[tz0 + z] |= (bits as u64) << (tx0 + BLOCK * (ty0 + y));
                    }
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lattice::Lattice;

    fn lattice(nx: usize, ny: usize, nz: usize) -> Lattice {
        Lattice::new(nx, ny, nz, 0, 0.01)
    }

    /// The active cells of the grid, as global coordinates, sorted.
    fn active_cells(g: &BlockGrid, blocks: &[u32]) -> Vec<(usize, usize, usize)> {
        let mut out = Vec::new();
        for &b in blocks {
            let (bx, by, bz) = g.coords(b as usize);
            for (lz, w) in g.cells(b as usize).iter().enumerate() {
                for bit in 0..64 {
                    if w >> bit & 1 != 0 {
                        out.push((bx * 8 + bit % 8, by * 8 + bit / 8, bz * 8 + lz));
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }

    fn box_around(
        (x, y, z): (usize, usize, usize),
        n: (usize, usize, usize),
    ) -> Vec<(usize, usize, usize)> {
        let mut out = Vec::new();
        for cz in z.saturating_sub(1)..=(z + 1).min(n.2 - 1) {
            for cy in y.saturating_sub(1)..=(y + 1).min(n.1 - 1) {
                for cx in x.saturating_sub(1)..=(x + 1).min(n.0 - 1) {
                    out.push((cx, cy, cz));
                }
            }
        }
        out.sort_unstable();
        out
    }

    #[test]
    fn an_inner_source_activates_its_box_in_its_block() {
        let mut g = BlockGrid::new(&lattice(24, 24, 24));
        g.mark_cell((11, 12, 13));
        let blocks = g.take_active();
        assert_eq!(blocks, vec![g.index(1, 1, 1) as u32]);
        assert_eq!(
            active_cells(&g, &blocks),
            box_around((11, 12, 13), (24, 24, 24))
        );
        assert!(g.take_active().is_empty(), "sources are used once");
    }

    #[test]
    fn a_corner_source_spills_into_the_blocks_it_touches() {
        let mut g = BlockGrid::new(&lattice(24, 24, 24));
        g.mark_cell((8, 15, 16));
        let blocks = g.take_active();
        assert_eq!(blocks.len(), 8, "{blocks:?}");
        assert_eq!(
            active_cells(&g, &blocks),
            box_around((8, 15, 16), (24, 24, 24))
        );
    }

    #[test]
    fn sources_at_the_lattice_edge_stay_inside_and_masks_add_up() {
        let n = (20, 9, 3);
        let mut g = BlockGrid::new(&lattice(n.0, n.1, n.2));
        assert_eq!((g.nbx, g.nby, g.nbz), (3, 2, 1));
        g.mark_cell((0, 0, 0));
        g.mark_cell((19, 8, 2));
        let blocks = g.take_active();
        let mut want = box_around((0, 0, 0), n);
        want.extend(box_around((19, 8, 2), n));
        want.sort_unstable();
        // The second box reaches x = 20 (inside block 2, outside the lattice): cells past
        // the lattice are kept in the mask and skipped by the solver (they hold no voxel).
        let got: Vec<_> = active_cells(&g, &blocks)
            .into_iter()
            .filter(|&(x, y, z)| x < n.0 && y < n.1 && z < n.2)
            .collect();
        assert_eq!(got, want);
        g.mark_all();
        assert_eq!(g.take_active().len(), g.len());
        assert!(g.take_active().is_empty());
    }
}
