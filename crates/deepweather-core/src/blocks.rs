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

use crate::bits::ones;
use crate::lattice::Lattice;

/// Cells per block edge.
pub const BLOCK: usize = 8;

/// A 512-bit set of the cells of one block: word `lz`, bit `lx + 8·ly`.
pub type CellMask = [u64; BLOCK];

/// Every cell of a block.
pub const ALL_CELLS: CellMask = [u64::MAX; BLOCK];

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
    /// The dilated sources of each block with sources, by part (kept for its memory).
    parts: Vec<Parts>,
}

/// A block's dilated sources split among the 27 blocks around it (see [`dilate`]): the parts
/// with a cell are the set bits of `present`; the others are left as they were.
#[derive(Clone, Copy, Debug)]
struct Parts {
    masks: [CellMask; 27],
    present: u32,
}

impl Default for Parts {
    fn default() -> Parts {
        Parts {
            masks: [[0; BLOCK]; 27],
            present: 0,
        }
    }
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
            parts: Vec::new(),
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

    /// ORs `mask` into the active cells of block `b`.
    fn activate(&mut self, b: usize, mask: &CellMask) {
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
        // Dilation in parallel (a pure function of each block's sources) into a buffer kept
        // across calls, activation in order; ORs commute and the list is sorted, so the
        // result is the same either way.
        let mut parts = std::mem::take(&mut self.parts);
        parts.resize(dirty.len(), Parts::default());
        let src = &self.src;
        parts
            .par_iter_mut()
            .zip(dirty.par_iter())
            .with_min_len(16)
            .for_each(|(p, &b)| {
                p.present = 0;
                dilate(&src[b as usize], |(dx, dy, dz), m| {
                    let d = dx + 3 * dy + 9 * dz;
                    p.present |= 1 << d;
                    p.masks[d] = m;
                });
            });
        for (p, &b) in parts.iter().zip(&dirty) {
            self.src[b as usize] = [0; BLOCK];
            let (bx, by, bz) = self.coords(b as usize);
            for d in ones(p.present) {
                // The neighbour d − 1 along each axis, skipped outside the grid.
                let (x, y, z) = (bx + d % 3, by + d / 3 % 3, bz + d / 9);
                if (1..=self.nbx).contains(&x)
                    && (1..=self.nby).contains(&y)
                    && (1..=self.nbz).contains(&z)
                {
                    self.activate(self.index(x - 1, y - 1, z - 1), &p.masks[d]);
                }
            }
        }
        self.parts = parts;
        let mut out = self.active.clone();
        out.sort_unstable();
        out
    }
}

/// The cells of column lx = 0 of every row of a block's z-plane word.
const COLUMN_0: u64 = 0x0101_0101_0101_0101;
/// Column lx = 7.
const COLUMN_7: u64 = COLUMN_0 << 7;
/// Row ly = 0 of a z-plane word.
const ROW_0: u64 = 0xFF;
/// Row ly = 7.
const ROW_7: u64 = ROW_0 << 56;

/// The cells within one cell of `m` along one axis, split among the block before (index 0),
/// the block itself (1) and the block after (2). Along x and y the cells move within each
/// z-plane word; along z whole words move.
fn along(m: &CellMask, axis: usize) -> [CellMask; 3] {
    let mut out = [[0u64; BLOCK]; 3];
    for (z, &w) in m.iter().enumerate() {
        match axis {
            // Within a row: a shift by one cell, without crossing into the next row.
            0 => {
                out[0][z] = (w & COLUMN_0) << 7;
                out[1][z] = w | (w << 1 & !COLUMN_0) | (w >> 1 & !COLUMN_7);
                out[2][z] = (w & COLUMN_7) >> 7;
            }
            // A row is 8 bits: a shift by 8 drops the rows that leave the block.
            1 => {
                out[0][z] = (w & ROW_0) << 56;
                out[1][z] = w | w << 8 | w >> 8;
                out[2][z] = (w & ROW_7) >> 56;
            }
            _ => {
                out[1][z] |= w;
                if z > 0 {
                    out[1][z - 1] |= w;
                }
                if z + 1 < BLOCK {
                    out[1][z + 1] |= w;
                }
            }
        }
    }
    if axis == 2 {
        out[0][BLOCK - 1] = m[0];
        out[2][0] = m[BLOCK - 1];
    }
    out
}

/// The cells within one cell (3×3×3) of the sources `src` of a block, split among the 27
/// blocks around it: `emit((dx, dy, dz), cells)` for each part with a cell, d = 0, 1, 2 for
/// the block before, the block itself, the block after. The box is the product of the three
/// one-axis dilations, so each part is one per axis in turn; empty parts are cut early.
fn dilate(src: &CellMask, mut emit: impl FnMut((usize, usize, usize), CellMask)) {
    for (dx, mx) in along(src, 0).iter().enumerate() {
        if is_zero(mx) {
            continue;
        }
        for (dy, my) in along(mx, 1).iter().enumerate() {
            if is_zero(my) {
                continue;
            }
            for (dz, mz) in along(my, 2).into_iter().enumerate() {
                if !is_zero(&mz) {
                    emit((dx, dy, dz), mz);
                }
            }
        }
    }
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
    fn scattered_sources_activate_exactly_the_union_of_their_boxes() {
        // Partial blocks at the far ends, sources on every kind of block face, edge, corner.
        let n = (30, 21, 17);
        let mut g = BlockGrid::new(&lattice(n.0, n.1, n.2));
        let mut r = 0x9E37_79B9_7F4A_7C15u64;
        let mut draw = |m: usize| {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (r % m as u64) as usize
        };
        let mut want = Vec::new();
        for round in 0..3 {
            want.clear();
            for _ in 0..40 + 60 * round {
                let c = (draw(n.0), draw(n.1), draw(n.2));
                g.mark_cell(c);
                want.extend(box_around(c, n));
            }
            want.sort_unstable();
            want.dedup();
            let blocks = g.take_active();
            assert!(
                blocks.windows(2).all(|w| w[0] < w[1]),
                "ascending, once each"
            );
            assert!(blocks.iter().all(|&b| !is_zero(g.cells(b as usize))));
            let got: Vec<_> = active_cells(&g, &blocks)
                .into_iter()
                .filter(|&(x, y, z)| x < n.0 && y < n.1 && z < n.2)
                .collect();
            assert_eq!(got, want, "round {round}");
        }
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
