//! The occupancy lattice: a dense grid over the patch plus an air margin in front of the
//! exterior face, mapping each cell to the voxel whose home it is (or `EMPTY`).
//!
//! Cell (ix, iy, kz) has index `ix + nx·(iy + ny·kz)`. `kz` counts from the front of the air
//! margin: wall depth index `iz = kz − margin`, so the exterior face is at `kz = margin`
//! (patch z = 0) and patch z of a cell centre is `(iz + ½)·h`.

/// Marks a cell that is no voxel's home.
pub const EMPTY: u32 = u32::MAX;

/// Number of lattice neighbours a voxel has springs to (6 faces + 12 edges).
pub const NEIGHBOURS: usize = 18;

/// The 18 neighbour offsets (dx, dy, dz). Opposite directions are paired: `opposite(k) = k ^ 1`.
/// The first six are the face neighbours.
pub const OFFSETS: [[i32; 3]; NEIGHBOURS] = [
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [-1, -1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [1, 0, 1],
    [-1, 0, -1],
    [1, 0, -1],
    [-1, 0, 1],
    [0, 1, 1],
    [0, -1, -1],
    [0, 1, -1],
    [0, -1, 1],
];

/// The direction opposite to `k`.
#[inline]
pub const fn opposite(k: usize) -> usize {
    k ^ 1
}

/// Rest length of a lattice spring in direction `k`, in units of h (1 or √2).
#[inline]
pub fn rest_factor(k: usize) -> f32 {
    if k < 6 {
        1.0
    } else {
        std::f32::consts::SQRT_2
    }
}

/// `x.floor()` without the call into libm that x86-64's baseline (no SSE4.1 `roundsd`)
/// makes of it: the same value for NaN and every `x` below 2⁶³ in magnitude (−0 aside, which
/// compares equal); ±∞ and larger values saturate at ±2⁶³, on the same side of every lattice
/// bound.
#[inline(always)]
fn floor(x: f64) -> f64 {
    let t = x as i64 as f64;
    if t > x {
        t - 1.0
    } else if x.is_nan() {
        x
    } else {
        t
    }
}

/// Division with remainder by a fixed divisor d ≥ 2 with one 128-bit multiplication instead
/// of a division: q = ⌊M·a / 2⁶⁴⌋ with M = ⌊(2⁶⁴ − 1)/d⌋ + 1 is exact for every 32-bit a
/// (Lemire, Kaser & Kurz, "Faster remainder by direct computation", Softw. Pract. Exp. 2019).
#[derive(Clone, Copy, Debug)]
pub struct FastDiv {
    m: u64,
    d: u32,
}

impl FastDiv {
    /// The divider for `d`; `None` for d < 2 or d ≥ 2³².
    pub fn new(d: usize) -> Option<FastDiv> {
        let d = u32::try_from(d).ok().filter(|&d| d >= 2)?;
        Some(FastDiv {
            m: u64::MAX / d as u64 + 1,
            d,
        })
    }

    /// (a / d, a % d).
    #[inline]
    pub fn div_rem(self, a: u32) -> (u32, u32) {
        let q = ((self.m as u128 * a as u128) >> 64) as u32;
        (q, a - q * self.d)
    }
}

/// Cell coordinates by [`FastDiv`] instead of division, for lattices whose cell indices fit
/// 32 bits and whose nx, ny are ≥ 2 ([`Lattice::coord_div`]): the same (ix, iy, kz) as
/// [`Lattice::coords`].
#[derive(Clone, Copy, Debug)]
pub struct CoordDiv {
    x: FastDiv,
    y: FastDiv,
}

impl CoordDiv {
    /// (ix, iy, kz) of `cell`.
    #[inline]
    pub fn coords(self, cell: u32) -> (usize, usize, usize) {
        let (r, ix) = self.x.div_rem(cell);
        let (kz, iy) = self.y.div_rem(r);
        (ix as usize, iy as usize, kz as usize)
    }
}

/// The occupancy grid and its geometry.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Lattice {
    pub nx: usize,
    pub ny: usize,
    /// Cells through the wall thickness.
    pub nz: usize,
    /// Cells of air in front of the exterior face.
    pub margin: usize,
    /// Lattice spacing, m.
    pub h: f64,
    /// cell → voxel id, or `EMPTY`.
    pub occupancy: Vec<u32>,
}

impl Lattice {
    /// An empty lattice.
    pub fn new(nx: usize, ny: usize, nz: usize, margin: usize, h: f64) -> Lattice {
        Lattice {
            nx,
            ny,
            nz,
            margin,
            h,
            occupancy: vec![EMPTY; nx * ny * (nz + margin)],
        }
    }

    /// Total cells along z, margin included.
    #[inline]
    pub fn nk(&self) -> usize {
        self.nz + self.margin
    }

    /// Number of cells.
    #[inline]
    pub fn cells(&self) -> usize {
        self.occupancy.len()
    }

    /// Cell index of (ix, iy, kz).
    #[inline]
    pub fn index(&self, ix: usize, iy: usize, kz: usize) -> usize {
        ix + self.nx * (iy + self.ny * kz)
    }

    /// (ix, iy, kz) of a cell index.
    #[inline]
    pub fn coords(&self, cell: usize) -> (usize, usize, usize) {
        // 32-bit divisions where they suffice (every lattice cell index fits voxels' u32
        // `cell`): several times faster than 64-bit ones, and this is on hot paths (the
        // walk's neighbours, the stats row's displacements).
        if cell <= u32::MAX as usize && self.nx <= u32::MAX as usize && self.ny <= u32::MAX as usize
        {
            let (c, nx, ny) = (cell as u32, self.nx as u32, self.ny as u32);
            let r = c / nx;
            return ((c - r * nx) as usize, (r % ny) as usize, (r / ny) as usize);
        }
        let ix = cell % self.nx;
        let r = cell / self.nx;
        (ix, r % self.ny, r / self.ny)
    }

    /// Dividers for [`CoordDiv::coords`], where they apply (every cell index fits 32 bits,
    /// nx, ny ≥ 2).
    pub fn coord_div(&self) -> Option<CoordDiv> {
        if self.occupancy.len() > u32::MAX as usize {
            return None;
        }
        Some(CoordDiv {
            x: FastDiv::new(self.nx)?,
            y: FastDiv::new(self.ny)?,
        })
    }

    /// (ix, iy, kz) of `cell`, by `div` ([`Lattice::coord_div`]) where it applies.
    #[inline]
    pub fn coords_by(&self, div: Option<CoordDiv>, cell: usize) -> (usize, usize, usize) {
        match div {
            Some(d) => d.coords(cell as u32),
            None => self.coords(cell),
        }
    }

    /// The neighbour of `cell` in direction `k`, if inside the lattice.
    #[inline]
    pub fn neighbour(&self, cell: usize, k: usize) -> Option<usize> {
        self.neighbour_at(self.coords(cell), k)
    }

    /// The neighbour in direction `k` of the cell at (ix, iy, kz), if inside the lattice.
    #[inline]
    pub fn neighbour_at(&self, (ix, iy, kz): (usize, usize, usize), k: usize) -> Option<usize> {
        let [dx, dy, dz] = OFFSETS[k];
        let x = ix as i64 + dx as i64;
        let y = iy as i64 + dy as i64;
        let z = kz as i64 + dz as i64;
        if x < 0
            || y < 0
            || z < 0
            || x >= self.nx as i64
            || y >= self.ny as i64
            || z >= self.nk() as i64
        {
            return None;
        }
        Some(self.index(x as usize, y as usize, z as usize))
    }

    /// The voxel whose home is the neighbour of `cell` in direction `k`.
    #[inline]
    pub fn neighbour_voxel(&self, cell: usize, k: usize) -> Option<u32> {
        self.neighbour(cell, k)
            .map(|c| self.occupancy[c])
            .filter(|&v| v != EMPTY)
    }

    /// Rest position (cell centre) of a cell in patch coordinates, m.
    #[inline]
    pub fn cell_centre(&self, cell: usize) -> [f64; 3] {
        self.centre(self.coords(cell))
    }

    /// Rest position of the cell at (ix, iy, kz) in patch coordinates, m.
    #[inline]
    pub fn centre(&self, (ix, iy, kz): (usize, usize, usize)) -> [f64; 3] {
        let h = self.h;
        [
            (ix as f64 + 0.5) * h,
            (iy as f64 + 0.5) * h,
            (kz as f64 - self.margin as f64 + 0.5) * h,
        ]
    }

    /// The cell containing patch point `p`, if inside the lattice.
    #[inline]
    pub fn cell_at(&self, p: [f64; 3]) -> Option<usize> {
        let fx = floor(p[0] / self.h);
        let fy = floor(p[1] / self.h);
        let fz = floor(p[2] / self.h) + self.margin as f64;
        if fx < 0.0
            || fy < 0.0
            || fz < 0.0
            || fx >= self.nx as f64
            || fy >= self.ny as f64
            || fz >= self.nk() as f64
        {
            return None;
        }
        Some(self.index(fx as usize, fy as usize, fz as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_division_is_exact() {
        let mut rng = crate::rng::Rng::new(1, crate::rng::Stream::Generator, 0, 0);
        for d in (2..200).chain([163, 1000, 4097, 65535, 65536, 1 << 20, u32::MAX as usize]) {
            let f = FastDiv::new(d).expect("divisor");
            let edges = [0, 1, d as u32 - 1, d as u32, u32::MAX - 1, u32::MAX];
            let draws = (0..2000).map(|_| (rng.uniform() * u32::MAX as f64) as u32);
            for a in edges.into_iter().chain(draws) {
                assert_eq!(f.div_rem(a), (a / d as u32, a % d as u32), "{a} / {d}");
            }
        }
        assert!(FastDiv::new(1).is_none() && FastDiv::new(1 << 32).is_none());
    }

    /// `coord_div` gives every cell's coordinates as `coords` does, and is absent where a
    /// divisor is 1.
    #[test]
    fn coordinates_by_multiplication_are_those_by_division() {
        for (nx, ny, nz) in [(2, 2, 1), (3, 5, 7), (164, 164, 37), (17, 2, 40)] {
            let lat = Lattice::new(nx, ny, nz, 3, 0.01);
            let d = lat.coord_div().expect("dividers");
            for c in 0..lat.cells() {
                assert_eq!(
                    d.coords(c as u32),
                    lat.coords(c),
                    "cell {c} of {nx}x{ny}x{nz}"
                );
            }
        }
        assert!(Lattice::new(1, 4, 4, 0, 0.01).coord_div().is_none());
        assert!(Lattice::new(4, 1, 4, 0, 0.01).coord_div().is_none());
    }

    #[test]
    fn floor_agrees_with_the_library_one() {
        let mut x = 1.0e-3f64;
        let mut n = 0;
        while x < 1.0e17 {
            for y in [
                x,
                x.next_up(),
                x.next_down(),
                x.trunc(),
                x.trunc().next_down(),
            ] {
                for z in [y, -y] {
                    assert_eq!(floor(z), z.floor(), "{z}");
                }
            }
            x = x * 1.37 + 0.113;
            n += 1;
        }
        assert!(n > 100, "{n}");
        assert!(floor(f64::NAN).is_nan());
        assert!(floor(f64::INFINITY) >= 9e18 && floor(f64::NEG_INFINITY) <= -9e18);
        assert_eq!(floor(-0.5), -1.0);
        assert_eq!(floor(2.0), 2.0);
    }
}
