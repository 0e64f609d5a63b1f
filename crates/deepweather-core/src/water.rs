//! Stage 1 — water (paper §4.3.1, DESIGN §5, docs/MODEL.md "Water").
//!
//! Rain falls on the exterior face inside the rain area (whole face, rectangle, ellipse or a
//! greyscale PNG mask) with the intensity and direction of the climate phase (a vector, or
//! wind speed and angle turned into driving rain with ISO 15927-3: I = (2/9)·U·R^(8/9)·cos θ).
//! Two transport modes write the same `voxels.saturation` field (s = θ/θ_s):
//!
//! - `particles` (default, the paper's method): `nps` particles per simulated second, each
//!   carrying p_w = a·i/(nps·3600) litres (Eq. 5), fly through empty cells under gravity (so
//!   cracks and gaps conduct water), land on exposed porous voxels, and random-walk through
//!   porous cells, hops chosen in proportion to the cells' conductance (permeability), with
//!   Russian roulette at every visited cell (Eq. 6, oriented: fuller voxels absorb less,
//!   saturated voxels never). Excess water moves on; particles that cannot enter run off;
//!   particles that leave the patch behind the face drain.
//! - `diffusion`: an explicit finite-volume solver of Eq. 4 with D = D₀·e^{B·θ_r}, substepped
//!   for stability, over the wet region only; the rain is a flux boundary that turns into a
//!   ponded (θ = θ_s) boundary once the surface saturates, the excess running off.
//!
//! Dry phases dry the exposed voxels. The ledger in `State::water` closes to rounding every
//! step: initial + rain in = held + in flight + run-off + drained + evaporated + reacted + fallen.

use rayon::prelude::*;

use crate::calibrate::{derive, MoistureParams, ABSORPTION_TABLE};
use crate::error::SceneError;
use crate::lattice::{CoordDiv, Lattice, EMPTY, OFFSETS};
use crate::material::{MaterialId, MaterialTable, MATERIAL_COUNT};
use crate::particles::{ParticleSet, ENTERED, STUCK, WALKING};
use crate::prefetch::prefetch;
use crate::rng::{Rng, Stream};
use crate::scene::{PhaseParams, RainParams, RainShape, Scene, Transport};
use crate::sim::StepContext;
use crate::state::State;
use crate::voxel::{VoxelSet, EXPOSED, FALLEN};

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.81;
/// Most hops one particle walks per step before it waits for the next step.
pub const MAX_HOPS_PER_STEP: u32 = 20_000;
/// Most free-flight substeps of one particle per step.
pub const MAX_FLIGHT_SUBSTEPS: u32 = 20_000;
/// Most surface re-entries of one landing (ponded intake ratio cap).
pub const MAX_TRIES: u16 = 64;
/// Speed of water leaving a porous surface into an empty cell, m/s (a film running off).
pub const FILM_SPEED_M_S: f64 = 0.2;
/// Continuum: cells below this relative water content θ_r exchange no water with each other
/// (they still receive it), so the cost follows the wet front.
pub const WET_THRESHOLD: f64 = 1e-4;
/// `cell_mat` marker of a cell that holds no water (empty, fallen or non-porous).
const NO_WATER: u8 = u8::MAX;
/// Continuum: a film (iron) saturates once a porous neighbour holds at least this relative
/// water content θ_r (a wet plaster wets the metal surface it touches).
pub const FILM_WETTING: f64 = 0.5;
/// Largest face-intensity ratio I/R of a rain direction vector (drops nearly horizontal).
pub const MAX_DRIVING_RATIO: f64 = 20.0;

/// The rain on the face in one phase.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FaceRain {
    /// Intensity through the exterior face, mm/h.
    pub intensity_mm_h: f64,
    /// Unit direction the drops travel (patch axes).
    pub direction: [f64; 3],
}

/// Rain on the exterior face for a phase: with wind (speed U > 0), driving rain per
/// ISO 15927-3, I = (2/9)·U·R^(8/9)·cos θ, drops travelling along (U sin θ, −v, U cos θ)
/// with v the drop speed; otherwise R·d_z/|d_y| for the direction d (R on a horizontal
/// surface; the ratio capped at `MAX_DRIVING_RATIO`).
pub fn face_rain(phase: &PhaseParams, rain: &RainParams) -> FaceRain {
    let r = phase.rain_mm_h.max(0.0);
    if phase.wind_speed_m_s > 0.0 {
        let th = phase.wind_angle_deg.to_radians();
        let u = phase.wind_speed_m_s;
        let intensity = (2.0 / 9.0) * u * r.powf(8.0 / 9.0) * th.cos().max(0.0);
        let d = normalise([u * th.sin(), -rain.speed_m_s, u * th.cos()]);
        return FaceRain {
            intensity_mm_h: intensity,
            direction: d,
        };
    }
    let d = normalise(phase.rain_direction);
    let intensity = if d[2] > 0.0 {
        r * (d[2] / d[1].abs().max(1e-12)).min(MAX_DRIVING_RATIO)
    } else {
        0.0
    };
    FaceRain {
        intensity_mm_h: intensity,
        direction: d,
    }
}

fn normalise(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > 0.0 {
        [v[0] / n, v[1] / n, v[2] / n]
    } else {
        [0.0, 0.0, 1.0]
    }
}

/// An axis-aligned box of lattice cells, [lo, hi) per axis (x, y, kz).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CellBox {
    pub lo: [usize; 3],
    pub hi: [usize; 3],
}

impl CellBox {
    fn of(ix: usize, iy: usize, kz: usize) -> CellBox {
        CellBox {
            lo: [ix, iy, kz],
            hi: [ix + 1, iy + 1, kz + 1],
        }
    }
    fn union(a: Option<CellBox>, b: Option<CellBox>) -> Option<CellBox> {
        match (a, b) {
            (None, x) | (x, None) => x,
            (Some(a), Some(b)) => Some(CellBox {
                lo: [0, 1, 2].map(|k| a.lo[k].min(b.lo[k])),
                hi: [0, 1, 2].map(|k| a.hi[k].max(b.hi[k])),
            }),
        }
    }
    fn grow(self, n: usize, dims: [usize; 3]) -> CellBox {
        CellBox {
            lo: [0, 1, 2].map(|k| self.lo[k].saturating_sub(n)),
            hi: [0, 1, 2].map(|k| (self.hi[k] + n).min(dims[k])),
        }
    }
    fn contains(&self, ix: usize, iy: usize, kz: usize) -> bool {
        ix >= self.lo[0]
            && ix < self.hi[0]
            && iy >= self.lo[1]
            && iy < self.hi[1]
            && kz >= self.lo[2]
            && kz < self.hi[2]
    }
    fn cells(&self) -> usize {
        (0..3).map(|k| self.hi[k] - self.lo[k]).product()
    }
}

/// Counters of the water stage (for performance reports), cumulative.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WaterCounters {
    /// Particle-steps processed (each particle handled in a step counts once).
    pub particles_processed: u64,
    /// Random-walk hops.
    pub hops: u64,
    /// Free-flight substeps.
    pub flight_substeps: u64,
    /// Continuum cell updates (cells × substeps).
    pub cell_updates: u64,
    /// Continuum substeps.
    pub substeps: u64,
}

/// Derived water parameters and scratch of a run. Only `next_particle`, `wet` and the
/// counters are state (checkpointed); the rest is rebuilt from the scene by [`setup`].
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct MoistureState {
    /// Serial number of the next particle.
    pub next_particle: u64,
    /// Continuum: wet region (cells with θ_r ≥ `WET_THRESHOLD`).
    pub wet: Option<CellBox>,
    /// Counters.
    pub counters: WaterCounters,
    /// Per material code: the derived parameters (calibrate.rs).
    #[serde(skip)]
    pub params: Vec<MoistureParams>,
    /// Per material code: absorption lookup table over s.
    #[serde(skip)]
    pub tables: Vec<Vec<f32>>,
    /// Rain weight ∈ [0, 1] of each face column `ix + nx·iy`.
    #[serde(skip)]
    pub weight: Vec<f32>,
    /// Cumulative weights (for drawing a column).
    #[serde(skip)]
    pub cdf: Vec<f64>,
    /// Rain area a of Eq. 5, m².
    #[serde(skip)]
    pub area_m2: f64,
    #[serde(skip)]
    cur: Vec<f64>,
    #[serde(skip)]
    next: Vec<f64>,
    #[serde(skip)]
    ex: Vec<f64>,
    #[serde(skip)]
    cell_mat: Vec<u8>,
    /// The particles' view of each cell ([`update_cell_codes`]), kept from stage to stage.
    #[serde(skip)]
    cell_code: Vec<u8>,
    /// The voxels whose material, `FALLEN` flag or cell occupancy changed since the water
    /// stage last updated `cell_code`: every stage that changes one pushes the voxel here
    /// (reactions, growth, falling). A state changed from outside the stages before its
    /// first step needs nothing: the first update builds every code. The landing planes
    /// ([`refresh_geometry`]) read it too: only the logged voxels' columns can change.
    #[serde(skip)]
    pub code_log: Vec<u32>,
    /// Per face column: the plane of its frontmost voxel in the wall (`u32::MAX`: none, or
    /// no rain weight), as of the last geometry change ([`refresh_geometry`]).
    #[serde(skip)]
    landing: Vec<u32>,
    /// The exposed porous voxels in the wall, in index order, as of the last geometry change.
    #[serde(skip)]
    exposed: Vec<u32>,
    #[serde(skip)]
    geometry_key: Option<(usize, u64, u64)>,
    /// Walks guessed in parallel ([`run_particles`]) since setup: applied, and walked again
    /// in order. Not state: they depend on the thread count, which the results do not.
    #[serde(skip)]
    pub guesses: GuessCounters,
}

/// How the parallel guesses of the particles' walks fared (cumulative), counting the
/// guesses with at least one roulette (the others cannot come out otherwise).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GuessCounters {
    /// Guessed walks whose roulettes came out as in order: applied as they were.
    pub applied: u64,
    /// Guessed walks in which a roulette came out otherwise at the saturation an earlier
    /// particle had left: walked again.
    pub redone: u64,
}

impl MoistureState {
    /// Bytes of the particles' cell codes, kept from step to step (one per cell once the
    /// walk has run).
    pub fn cell_code_bytes(&self) -> usize {
        self.cell_code.capacity()
    }
}

/// Rebuilds the water setup of a resumed run, keeping the state parts of `saved`.
pub fn restore(
    scene: &Scene,
    materials: &MaterialTable,
    lattice: &Lattice,
    saved: &MoistureState,
) -> Result<MoistureState, SceneError> {
    let mut m = setup(scene, materials, lattice)?;
    m.next_particle = saved.next_particle;
    m.wet = saved.wet;
    m.counters = saved.counters;
    Ok(m)
}

/// Builds the water setup of a run: derived material parameters and the rain area (loading
/// the PNG mask for `shape = "mask"`).
pub fn setup(
    scene: &Scene,
    materials: &MaterialTable,
    lattice: &Lattice,
) -> Result<MoistureState, SceneError> {
    let h = lattice.h;
    let params: Vec<MoistureParams> = MaterialId::ALL
        .iter()
        .map(|&m| derive(materials.get(m), h))
        .collect();
    // A film (iron) or a cavity (space, porosity 1) takes any particle until it is full: a
    // film forms on the first water, free water pools in a hollow; porous materials use
    // their fitted curve.
    let tables = MaterialId::ALL
        .iter()
        .zip(&params)
        .map(|(&m, p)| {
            if p.film || materials.get(m).porosity >= 0.999 {
                let mut t = vec![1.0f32; ABSORPTION_TABLE];
                t[ABSORPTION_TABLE - 1] = 0.0;
                t
            } else {
                p.walk.curve.table()
            }
        })
        .collect();
    let weight = rain_weights(&scene.rain, lattice)?;
    let mut cdf = Vec::with_capacity(weight.len());
    let mut acc = 0.0;
    for &w in &weight {
        acc += w as f64;
        cdf.push(acc);
    }
    Ok(MoistureState {
        params,
        tables,
        area_m2: acc * h * h,
        weight,
        cdf,
        ..Default::default()
    })
}

/// Rain weight of each face column (cell centre inside the area; the mask's grey level).
pub fn rain_weights(rain: &RainParams, lattice: &Lattice) -> Result<Vec<f32>, SceneError> {
    let (nx, ny, h) = (lattice.nx, lattice.ny, lattice.h);
    let mask = if rain.shape == RainShape::Mask {
        Some(load_mask(&rain.mask)?)
    } else {
        None
    };
    let mut w = vec![0.0f32; nx * ny];
    let [x0, y0, x1, y1] = rain.rect;
    for iy in 0..ny {
        for ix in 0..nx {
            let x = (ix as f64 + 0.5) * h;
            let y = (iy as f64 + 0.5) * h;
            w[ix + nx * iy] = match rain.shape {
                RainShape::Face => 1.0,
                RainShape::Rect => {
                    if x >= x0 && x <= x1 && y >= y0 && y <= y1 {
                        1.0
                    } else {
                        0.0
                    }
                }
                RainShape::Ellipse => {
                    let cx = 0.5 * (x0 + x1.min(nx as f64 * h));
                    let cy = 0.5 * (y0 + y1.min(ny as f64 * h));
                    let rx = 0.5 * (x1.min(nx as f64 * h) - x0);
                    let ry = 0.5 * (y1.min(ny as f64 * h) - y0);
                    let (u, v) = ((x - cx) / rx, (y - cy) / ry);
                    if u * u + v * v <= 1.0 {
                        1.0
                    } else {
                        0.0
                    }
                }
                RainShape::Mask => {
                    let (mw, mh, px) = mask.as_ref().expect("mask loaded");
                    // Image row 0 is the top of the face.
                    let u = ((ix as f64 + 0.5) / nx as f64 * *mw as f64) as usize;
                    let v = ((1.0 - (iy as f64 + 0.5) / ny as f64) * *mh as f64) as usize;
                    px[u.min(mw - 1) + mw * v.min(mh - 1)]
                }
            };
        }
    }
    Ok(w)
}

/// Loads a PNG as grey levels in [0, 1] (colour images by luminance, alpha multiplies).
pub fn load_mask(path: &str) -> Result<(usize, usize, Vec<f32>), SceneError> {
    let err = |m: String| SceneError::new("rain.mask", format!("`{path}`: {m}"));
    let file = std::fs::File::open(path).map_err(|e| err(format!("cannot open: {e}")))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .map_err(|e| err(format!("not a PNG image: {e}")))?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| err(format!("cannot decode the PNG image: {e}")))?;
    let (w, h) = (info.width as usize, info.height as usize);
    if w == 0 || h == 0 {
        return Err(err("the image is empty".into()));
    }
    let ch = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => return Err(err("indexed colour was not expanded".into())),
    };
    let mut px = Vec::with_capacity(w * h);
    for y in 0..h {
        let row = &buf[y * info.line_size..(y + 1) * info.line_size];
        for x in 0..w {
            let p = &row[x * ch..(x + 1) * ch];
            let (g, a) = match ch {
                1 => (p[0] as f32, 255.0),
                2 => (p[0] as f32, p[1] as f32),
                3 => (
                    0.2126 * p[0] as f32 + 0.7152 * p[1] as f32 + 0.0722 * p[2] as f32,
                    255.0,
                ),
                _ => (
                    0.2126 * p[0] as f32 + 0.7152 * p[1] as f32 + 0.0722 * p[2] as f32,
                    p[3] as f32,
                ),
            };
            px.push((g / 255.0) * (a / 255.0));
        }
    }
    Ok((w, h, px))
}

/// Runs the water stage for one step.
pub fn run(state: &mut State, ctx: &StepContext) {
    let rain = face_rain(ctx.phase, &ctx.scene.rain);
    refresh_geometry(state);
    match ctx.scene.simulation.transport {
        Transport::Particles => run_particles(state, ctx, &rain),
        Transport::Diffusion => {
            // Particles left over from a mode switch still finish their paths.
            if state.particles.is_empty() {
                // No walk to read the cell codes: dropped, and built again if one comes.
                state.moisture.cell_code.clear();
                state.moisture.code_log.clear();
            } else {
                run_particles(
                    state,
                    ctx,
                    &FaceRain {
                        intensity_mm_h: 0.0,
                        ..rain
                    },
                );
            }
            run_diffusion(state, ctx, &rain);
        }
    }
    if rain.intensity_mm_h <= 0.0 {
        dry(state, ctx);
    }
}

/// Voxels per task of the exposed voxels' scan ([`refresh_geometry`]).
const EXPOSED_CHUNK: usize = 1 << 16;

/// The exposed (`EXPOSED`, not `FALLEN`) voxels of a porous material among `flags` and
/// `material`, the voxels from `base` on, in index order. Eight flags are tested at once,
/// so that the runs of voxels inside the wall cost a load and a test per eight.
fn exposed_in(flags: &[u8], material: &[u8], porous: &[bool; 256], base: usize) -> Vec<u32> {
    let mut out = Vec::new();
    let mut take = |i: usize| {
        if flags[i] & (EXPOSED | FALLEN) == EXPOSED && porous[material[i] as usize] {
            out.push((base + i) as u32);
        }
    };
    let any = u64::from_ne_bytes([EXPOSED; 8]);
    let words = flags.len() / 8;
    for w in 0..words {
        let bytes: [u8; 8] = flags[w * 8..w * 8 + 8].try_into().expect("eight flags");
        if u64::from_ne_bytes(bytes) & any != 0 {
            (w * 8..w * 8 + 8).for_each(&mut take);
        }
    }
    (words * 8..flags.len()).for_each(take);
    out
}

/// Rebuilds the exposed-voxel list and the continuum landing cells when the geometry changed
/// (voxels fell or were created): the exposed porous voxels in the wall, by a scan of the
/// flags in parallel tasks, eight at a time ([`exposed_in`]), and per face column with rain
/// weight the plane of its frontmost voxel in the wall: again for the columns of the voxels
/// logged since the last water stage, or (the first time, or after many changes) for every
/// column, plane by plane (contiguous cells, the columns still open). The same lists as a
/// scan of every voxel and of every column front to back.
fn refresh_geometry(state: &mut State) {
    let key = (
        state.voxels.len(),
        state.events.fallen_voxels,
        state.events.created_voxels,
    );
    let ms = &mut state.moisture;
    if ms.geometry_key == Some(key) {
        return;
    }
    ms.geometry_key = Some(key);
    let v = &state.voxels;
    let mut porous = [false; 256];
    for (m, p) in ms.params.iter().enumerate().take(256) {
        porous[m] = p.porous;
    }
    let parts: Vec<Vec<u32>> = v
        .flags
        .par_chunks(EXPOSED_CHUNK)
        .zip(v.material.par_chunks(EXPOSED_CHUNK))
        .enumerate()
        .map(|(c, (flags, material))| exposed_in(flags, material, &porous, c * EXPOSED_CHUNK))
        .collect();
    ms.exposed.clear();
    for part in &parts {
        ms.exposed.extend_from_slice(part);
    }
    let lat = &state.lattice;
    let plane = lat.nx * lat.ny;
    let raining = |col: usize| ms.weight.get(col).copied().unwrap_or(0.0) > 0.0;
    let in_wall = |c: usize| {
        let w = lat.occupancy[c];
        w != EMPTY && v.flags[w as usize] & FALLEN == 0
    };
    if ms.landing.len() == plane && ms.code_log.len() <= plane / 64 {
        // Only the columns of the voxels that fell, were created or changed since the last
        // water stage can have a new frontmost voxel ([`MoistureState::code_log`]).
        for &w in &ms.code_log {
            let col = v.cell[w as usize] as usize % plane;
            if raining(col) {
                ms.landing[col] = (0..lat.nk())
                    .find(|&kz| in_wall(col + kz * plane))
                    .map_or(u32::MAX, |kz| kz as u32);
            }
        }
        return;
    }
    ms.landing.clear();
    ms.landing.resize(plane, u32::MAX);
    let mut open: Vec<u32> = (0..plane as u32)
        .filter(|&col| raining(col as usize))
        .collect();
    for kz in 0..lat.nk() {
        if open.is_empty() {
            break;
        }
        open.retain(|&col| {
            let found = in_wall(col as usize + kz * plane);
            if found {
                ms.landing[col as usize] = kz as u32;
            }
            !found
        });
    }
}

/// Drying of exposed porous voxels in a dry phase: s ← s·exp(−rate·dt).
fn dry(state: &mut State, ctx: &StepContext) {
    let h3_l = ctx.scene.patch.h.powi(3) * 1000.0;
    let v = &mut state.voxels;
    let mut evaporated = 0.0;
    for &i in &state.moisture.exposed {
        let i = i as usize;
        let s0 = v.saturation[i];
        if s0 <= 0.0 {
            continue;
        }
        let p = ctx.materials.by_code(v.material[i]);
        let keep = (-p.drying_rate_per_h * ctx.dt / 3600.0).exp();
        let s1 = (s0 as f64 * keep) as f32;
        v.saturation[i] = s1;
        evaporated += (s0 as f64 - s1 as f64) * p.theta_s * h3_l;
    }
    state.water.evaporated_l += evaporated;
}

/// Where a particle went at the end of its processing in a step.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Fate {
    Alive,
    Absorbed,
    RunOff,
    Drained,
}

/// Read-only context of the particle walk.
struct Walk<'a> {
    lat: &'a Lattice,
    material: &'a [u8],
    /// Per cell: 0 where no voxel is in the wall (empty or fallen), else the voxel's
    /// material + 1 ([`cell_codes`]).
    code: &'a [u8],
    params: &'a [MoistureParams],
    tables: &'a [Vec<f32>],
    cap_l: [f64; MATERIAL_COUNT],
    tries: [f64; MATERIAL_COUNT],
    dt: f64,
    /// Cells below this index (the planes in front of the frontmost voxel) are all empty.
    clear_below: usize,
    /// The walk's hop weights by material pair ([`Hops`]).
    hops: Hops,
    /// Dividers for the walk's cell coordinates, where they apply.
    div: Option<CoordDiv>,
}

/// What a walking particle sees of a face neighbour, by its cell's material and the
/// neighbour's cell code ([`cell_codes`]: 0 empty, else the material + 1): the hop's
/// conductance (empty: open, the cell's own g; a film: the cell's own g; porous: the
/// harmonic mean of the two g, as `2·g·g₂/(g + g₂)`; otherwise none) and the kind of hop
/// (1 open, 2 film, 3 porous, 0 none), computed once per stage instead of per hop.
#[derive(Clone, Copy)]
struct Hops {
    /// By the cell's material and the neighbour's code.
    cond: [[f64; CODE_MASK + 1]; MATERIAL_COUNT],
    /// By the neighbour's code.
    kind: [u8; CODE_MASK + 1],
}

/// Cell codes run from 0 to [`MATERIAL_COUNT`]; the tables by code have this many + 1
/// entries (a power of two), so that a code masked with it needs no bounds check.
const CODE_MASK: usize = (MATERIAL_COUNT + 1).next_power_of_two() - 1;

impl Hops {
    fn new(params: &[MoistureParams]) -> Hops {
        let mut h = Hops {
            cond: [[0.0; CODE_MASK + 1]; MATERIAL_COUNT],
            kind: [0; CODE_MASK + 1],
        };
        h.kind[0] = 1;
        for (m, p) in params.iter().enumerate().take(MATERIAL_COUNT) {
            h.cond[m][0] = p.conductance_m2_s;
        }
        for (m2, p2) in params.iter().enumerate().take(MATERIAL_COUNT) {
            let code = m2 + 1;
            h.kind[code] = if p2.film {
                2
            } else if p2.porous {
                3
            } else {
                0
            };
            for (m, p) in params.iter().enumerate().take(MATERIAL_COUNT) {
                let (g, g2) = (p.conductance_m2_s, p2.conductance_m2_s);
                h.cond[m][code] = match h.kind[code] {
                    2 => g,
                    3 if g + g2 > 0.0 => 2.0 * g * g2 / (g + g2),
                    _ => 0.0,
                };
            }
        }
        h
    }
}

impl Walk<'_> {
    #[inline]
    fn voxel_at(&self, cell: usize) -> Option<usize> {
        (self.code[cell] != 0).then(|| self.lat.occupancy[cell] as usize)
    }

    /// Whether a voxel of material `m`, at saturation `s`, absorbs a particle that draws `u`
    /// (Eq. 6).
    #[inline]
    fn absorbs_at(&self, m: usize, s: f32, u: f64) -> bool {
        let t = &self.tables[m];
        // The index of s clamped to [0, 1] (0 for NaN): the cast saturates, then the clamp.
        let last = ABSORPTION_TABLE - 1;
        let x = ((s as f64 * last as f64) as i32).clamp(0, last as i32) as usize;
        u < t[x] as f64
    }

    #[inline]
    fn absorbs(&self, m: usize, s: f32, rng: &mut Rng) -> bool {
        self.absorbs_at(m, s, rng.uniform())
    }

    /// [`deposit`] into `sat`, the saturation of a voxel of material `m`, at its capacity.
    #[inline]
    fn deposit_at(&self, m: usize, sat: &mut f32, water: f64, carry: &mut f64) -> f64 {
        deposit(sat, self.cap_l[m], water, carry)
    }
}

/// Deposits `water` (plus the rounding carry) into voxel saturation `sat` of capacity
/// `cap_l`; returns the water the particle still carries (0 when done). What was actually
/// stored (after f32 rounding) is exactly what leaves the particle and the carry.
#[inline]
fn deposit(sat: &mut f32, cap_l: f64, water: f64, carry: &mut f64) -> f64 {
    let s0 = *sat as f64;
    let want = water + *carry;
    let target = (s0 + want / cap_l).min(1.0);
    let s1 = target as f32;
    *sat = s1;
    let stored = (s1 as f64 - s0) * cap_l;
    let left = want - stored;
    if target >= 1.0 && left > 1e-6 * cap_l {
        *carry = 0.0;
        left
    } else {
        *carry = left;
        0.0
    }
}

#[allow(clippy::needless_range_loop)]
fn run_particles(state: &mut State, ctx: &StepContext, rain: &FaceRain) {
    let State {
        lattice,
        voxels,
        water,
        particles,
        moisture,
        ..
    } = state;
    let h = lattice.h;
    let q_face = rain.intensity_mm_h / 3.6e6; // m/s
    let mut cap_l = [0.0; MATERIAL_COUNT];
    let mut tries = [0.0; MATERIAL_COUNT];
    for m in 0..MATERIAL_COUNT {
        let p = &moisture.params[m];
        cap_l[m] = p.theta_s * h * h * h * 1000.0;
        tries[m] = if p.film || !p.porous {
            1.0
        } else if q_face > 0.0 {
            (p.intake_m_s / q_face).min(MAX_TRIES as f64)
        } else {
            MAX_TRIES as f64
        };
    }

    // Spawn: nps particles per simulated second, p_w = a·i/(nps·3600) litres (Eq. 5).
    let nps = ctx.scene.rain.particles_per_s;
    if rain.intensity_mm_h > 0.0 && moisture.area_m2 > 0.0 && nps > 0.0 {
        let n = ((ctx.time_s + ctx.dt) * nps).floor() - (ctx.time_s * nps).floor();
        let p_w = moisture.area_m2 * rain.intensity_mm_h / (nps * 3600.0);
        let total = *moisture.cdf.last().expect("columns");
        let d = rain.direction;
        let speed = ctx.scene.rain.speed_m_s;
        let margin_z = lattice.margin as f64 * h;
        let top = lattice.ny as f64 * h;
        for k in 0..n as u64 {
            let mut rng = Rng::new(ctx.seed, Stream::Rain, ctx.step, k);
            let u = rng.uniform() * total;
            let col = moisture
                .cdf
                .partition_point(|&c| c <= u)
                .min(moisture.cdf.len() - 1);
            let (ix, iy) = (col % lattice.nx, col / lattice.nx);
            let tx = (ix as f64 + rng.uniform()) * h;
            let ty = (iy as f64 + rng.uniform()) * h;
            // Start in front of the face, back along the drop's path (inside the lattice).
            let mut back = (margin_z - 1e-6 * h) / d[2];
            if d[1] < 0.0 {
                back = back.min((top - 1e-6 * h - ty) / -d[1]);
            }
            let pos = [tx - d[0] * back, ty - d[1] * back, -d[2] * back];
            let vel = [d[0] * speed, d[1] * speed, d[2] * speed];
            particles.push(
                moisture.next_particle,
                pos.map(|x| x as f32),
                vel.map(|x| x as f32),
                p_w,
            );
            moisture.next_particle += 1;
            water.rain_in_l += p_w;
        }
    }

    update_cell_codes(lattice, voxels, moisture);
    let walk = Walk {
        lat: lattice,
        material: &voxels.material,
        code: &moisture.cell_code,
        params: &moisture.params,
        tables: &moisture.tables,
        cap_l,
        tries,
        dt: ctx.dt,
        clear_below: clear_planes(lattice) * lattice.nx * lattice.ny,
        hops: Hops::new(&moisture.params),
        div: lattice.coord_div(),
    };
    // Particles move in waves. A flight reads only the geometry, so in each wave every
    // particle in flight flies in parallel until it meets a voxel, leaves or pauses; then, in
    // particle order, each one that flew handles what it met and walks (the walk changes
    // saturations, which later particles read) until it is done for the step or takes off
    // again, into the next wave. Each particle's draws come from its own stream, so the
    // result does not depend on the thread count.
    let sat = &mut voxels.saturation;
    let mut keep = vec![true; particles.len()];
    let mut counters = moisture.counters;
    let mut trips: Vec<Trip> = Vec::new();
    let mut batch: Vec<usize> = Vec::new();
    for i in 0..particles.len() {
        if particles.flags[i] & STUCK != 0 {
            trips.push(Trip::idle());
            continue;
        }
        counters.particles_processed += 1;
        trips.push(Trip {
            rng: Rng::new(ctx.seed, Stream::Walk, ctx.step, particles.id[i]),
            fl: Flier {
                p: particles.pos[i].map(|x| x as f64),
                v: particles.vel[i].map(|x| x as f64),
                time_left: walk.dt,
                flights: 0,
            },
            hops: 0,
        });
        batch.push(i);
    }
    let mut next: Vec<usize> = Vec::new();
    let mut undo = Vec::new();
    let mut marks = Marks::new(walk.material.len());
    let guessing = rayon::current_num_threads() > 1;
    let mut guessed = moisture.guesses;
    while !batch.is_empty() {
        // The wave's fliers; in the first wave the others were walking when the step began
        // (only a particle's own moves change its flags, so they are the same below).
        let flying: Vec<usize> = batch
            .iter()
            .copied()
            .filter(|&i| particles.flags[i] & WALKING == 0)
            .collect();
        let mut flights = fly_all(&walk, &flying, &trips).into_iter();
        let ends: Vec<Option<Flight>> = batch
            .iter()
            .map(|&i| {
                (particles.flags[i] & WALKING == 0).then(|| {
                    let (fl, end) = flights.next().expect("one flight per flier");
                    trips[i].fl = fl;
                    end
                })
            })
            .collect();
        // With more than one thread the walks are first guessed in parallel against the
        // saturations as they are now; in particle order each guess whose roulettes come
        // out as they would in order is applied ([`apply`]), and the others walk again.
        let guesses = if guessing && batch.len() >= 2 * GUESS_CHUNK {
            guess_all(&walk, particles, &trips, &batch, &ends, sat)
        } else {
            Vec::new()
        };
        next.clear();
        for (j, &i) in batch.iter().enumerate() {
            let mut rolled = false;
            let applied = guesses.get(j / GUESS_CHUNK).and_then(|(g, log)| {
                let g = &g[j % GUESS_CHUNK];
                let log = &log[g.log.clone()];
                rolled = !log.is_empty();
                let w0 = particles.water_l[i];
                let carry = &mut water.carry_l;
                let left = apply(&walk, log, w0, sat, carry, &mut marks, &mut undo)?;
                Some((
                    Walker {
                        water_l: left,
                        ..g.p
                    },
                    g.trip.clone(),
                    g.next,
                ))
            });
            match applied {
                Some(_) if rolled => guessed.applied += 1,
                None if rolled => guessed.redone += 1,
                _ => {}
            }
            let then = match applied {
                Some((p, trip, then)) => {
                    p.put(particles, i);
                    trips[i] = trip;
                    then
                }
                None => {
                    let mut p = Walker::take(particles, i);
                    let mut soil = Direct {
                        sat,
                        carry: &mut water.carry_l,
                        marks: &mut marks,
                    };
                    let then = resume(&walk, &mut p, &mut trips[i], ends[j], &mut soil);
                    p.put(particles, i);
                    then
                }
            };
            let fate = match then {
                Next::Fly => {
                    next.push(i);
                    continue;
                }
                Next::Done(fate) => fate,
            };
            let trip = &trips[i];
            counters.flight_substeps += trip.fl.flights as u64;
            counters.hops += trip.hops as u64;
            let w = particles.water_l[i];
            match fate {
                Fate::Alive => continue,
                Fate::Absorbed => {}
                Fate::RunOff => water.runoff_l += w,
                Fate::Drained => water.drained_l += w,
            }
            keep[i] = false;
        }
        marks.clear();
        std::mem::swap(&mut batch, &mut next);
    }
    moisture.counters = counters;
    moisture.guesses = guessed;
    particles.retain(&keep);
}

/// A particle in free flight: position and velocity (m, m/s, patch coordinates), the time
/// left in this step (s) and the substeps flown in it.
#[derive(Clone, Copy, Debug)]
struct Flier {
    p: [f64; 3],
    v: [f64; 3],
    time_left: f64,
    flights: u32,
}

/// How a stretch of free flight ended.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Flight {
    /// Out of this step's time or substeps: still in flight.
    Paused,
    /// Out of the lattice.
    Left,
    /// Into `cell`, held by voxel `vox`, from `prev`.
    Hit {
        cell: usize,
        vox: usize,
        prev: [f64; 3],
    },
}

/// Flies `f` through empty cells, substep by substep (semi-implicit Euler under gravity, at
/// most 0.3 h per substep), until it enters a voxel's cell, leaves the lattice or runs out
/// of the step. Reads only the geometry, so particles fly independently of one another.
fn fly(walk: &Walk, f: &mut Flier) -> Flight {
    let h = walk.lat.h;
    loop {
        if f.time_left <= 0.0 || f.flights >= MAX_FLIGHT_SUBSTEPS {
            return Flight::Paused;
        }
        f.flights += 1;
        let v = &mut f.v;
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(0.05);
        let dtau = (0.3 * h / speed).min(f.time_left);
        f.time_left -= dtau;
        v[1] -= GRAVITY_M_S2 * dtau;
        let prev = f.p;
        for (x, &vk) in f.p.iter_mut().zip(v.iter()) {
            *x += vk * dtau;
        }
        let Some(cell) = walk.lat.cell_at(f.p) else {
            return Flight::Left;
        };
        if cell < walk.clear_below {
            continue;
        }
        if let Some(vox) = walk.voxel_at(cell) {
            return Flight::Hit { cell, vox, prev };
        }
    }
}

/// A particle's progress through one step: its random stream, its flight (position,
/// velocity, time left and substeps flown) and the hops it walked.
#[derive(Clone, Debug)]
struct Trip {
    rng: Rng,
    fl: Flier,
    hops: u32,
}

impl Trip {
    /// The trip of a particle that does not move this step (stuck).
    fn idle() -> Trip {
        Trip {
            rng: Rng::new(0, Stream::Walk, 0, 0),
            fl: Flier {
                p: [0.0; 3],
                v: [0.0; 3],
                time_left: 0.0,
                flights: 0,
            },
            hops: 0,
        }
    }
}

/// What a particle does after [`resume`].
#[derive(Clone, Copy, Debug)]
enum Next {
    /// Flies from `trip.fl` in the next wave.
    Fly,
    /// Done for this step.
    Done(Fate),
}

/// Flies the particles `who` from their trips' fliers, in parallel (few of them: inline),
/// [`FLY_LANES`] at a time with [`fly_lanes`] where the CPU has AVX.
fn fly_all(walk: &Walk, who: &[usize], trips: &[Trip]) -> Vec<(Flier, Flight)> {
    #[cfg(target_arch = "x86_64")]
    let lanes = is_x86_feature_detected!("avx");
    #[cfg(not(target_arch = "x86_64"))]
    let lanes = false;
    let chunk = |c: &[usize]| -> Vec<(Flier, Flight)> {
        let mut fl: Vec<Flier> = c.iter().map(|&i| trips[i].fl).collect();
        let mut ends = vec![Flight::Paused; fl.len()];
        if lanes {
            // SAFETY: the CPU has AVX (checked above).
            #[cfg(target_arch = "x86_64")]
            unsafe {
                fly_lanes(walk, &mut fl, &mut ends)
            };
        } else {
            for (f, e) in fl.iter_mut().zip(ends.iter_mut()) {
                *e = fly(walk, f);
            }
        }
        fl.into_iter().zip(ends).collect()
    };
    if who.len() < 256 {
        chunk(who)
    } else {
        who.par_chunks(128).flat_map_iter(chunk).collect()
    }
}

/// Particles flown side by side by [`fly_lanes`]: two AVX vectors of four.
const FLY_LANES: usize = 8;

/// [`fly`] for many fliers, [`FLY_LANES`] at a time: the substeps' arithmetic runs in AVX
/// vectors (the same IEEE operations in the same order, so the same bits), the cell lookups
/// lane by lane; a lane whose flight ends takes the next flier.
///
/// # Safety
/// The CPU must have AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn fly_lanes(walk: &Walk, fliers: &mut [Flier], ends: &mut [Flight]) {
    use std::arch::x86_64::*;
    const N: usize = FLY_LANES;
    let lat = walk.lat;
    let (nx, ny, nk) = (lat.nx as f64, lat.ny as f64, lat.nk() as f64);
    let mut next = 0;
    let c_step = _mm256_set1_pd(0.3 * lat.h);
    let c_min = _mm256_set1_pd(0.05);
    let c_g = _mm256_set1_pd(GRAVITY_M_S2);
    let c_h = _mm256_set1_pd(lat.h);
    let c_margin = _mm256_set1_pd(lat.margin as f64);
    // The planes below `clear_below` hold no voxel: a lane inside the lattice and in one of
    // them flies on (`c < clear_below` exactly when its plane is below theirs, the cell
    // index being x + nx·(y + ny·z) with x and y inside).
    let (c_nx, c_ny) = (_mm256_set1_pd(nx), _mm256_set1_pd(ny));
    let c_clear = _mm256_set1_pd((walk.clear_below / (lat.nx * lat.ny)) as f64);
    let c_zero = _mm256_setzero_pd();
    // The lanes: which flier each holds (MAX: none), and its state.
    let mut who = [usize::MAX; N];
    let mut p = [[0.0f64; N]; 3];
    let mut v = [[0.0f64; N]; 3];
    let mut t = [0.0f64; N];
    let mut fl = [0u32; N];
    macro_rules! store {
        ($l:expr, $end:expr) => {{
            let l = $l;
            let f = &mut fliers[who[l]];
            f.p = [p[0][l], p[1][l], p[2][l]];
            f.v = [v[0][l], v[1][l], v[2][l]];
            f.time_left = t[l];
            f.flights = fl[l];
            ends[who[l]] = $end;
            who[l] = usize::MAX;
        }};
    }
    loop {
        // Fill the empty lanes; a flight out of time or substeps pauses before it moves.
        let mut live = 0;
        for l in 0..N {
            loop {
                if who[l] == usize::MAX {
                    if next == fliers.len() {
                        break;
                    }
                    let f = fliers[next];
                    who[l] = next;
                    next += 1;
                    for a in 0..3 {
                        p[a][l] = f.p[a];
                        v[a][l] = f.v[a];
                    }
                    t[l] = f.time_left;
                    fl[l] = f.flights;
                }
                if t[l] <= 0.0 || fl[l] >= MAX_FLIGHT_SUBSTEPS {
                    store!(l, Flight::Paused);
                    continue;
                }
                break;
            }
            if who[l] != usize::MAX {
                live += 1;
                fl[l] += 1;
            }
        }
        if live == 0 {
            return;
        }
        // One substep of every lane (empty lanes move harmlessly): semi-implicit Euler.
        let prev = p;
        let mut cell = [[0.0f64; N]; 3];
        // The same, as integers (exact wherever they are within the lattice: the floor of
        // a coordinate is an integer, and the conversion truncates).
        let mut icell = [[0i32; N]; 3];
        // Bit per lane: inside the lattice, in a clear plane.
        let mut clear = 0u32;
        for o in (0..N).step_by(4) {
            let mut f3 = [c_zero; 3];
            let ld = |x: &[f64; N]| _mm256_loadu_pd(x.as_ptr().add(o));
            let (vx, mut vy, vz) = (ld(&v[0]), ld(&v[1]), ld(&v[2]));
            let ss = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(vx, vx), _mm256_mul_pd(vy, vy)),
                _mm256_mul_pd(vz, vz),
            );
            let speed = _mm256_max_pd(_mm256_sqrt_pd(ss), c_min);
            let tl = ld(&t);
            let dtau = _mm256_min_pd(_mm256_div_pd(c_step, speed), tl);
            _mm256_storeu_pd(t.as_mut_ptr().add(o), _mm256_sub_pd(tl, dtau));
            vy = _mm256_sub_pd(vy, _mm256_mul_pd(c_g, dtau));
            _mm256_storeu_pd(v[1].as_mut_ptr().add(o), vy);
            for (a, va) in [vx, vy, vz].into_iter().enumerate() {
                let x = _mm256_add_pd(ld(&p[a]), _mm256_mul_pd(va, dtau));
                _mm256_storeu_pd(p[a].as_mut_ptr().add(o), x);
                let mut f = _mm256_round_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(
                    _mm256_div_pd(x, c_h),
                );
                if a == 2 {
                    f = _mm256_add_pd(f, c_margin);
                }
                _mm256_storeu_pd(cell[a].as_mut_ptr().add(o), f);
                _mm_storeu_si128(icell[a].as_mut_ptr().add(o).cast(), _mm256_cvttpd_epi32(f));
                f3[a] = f;
            }
            // The bounds of the lane loop below, with the clear planes' for z (at most nk),
            // as ordered compares (false for NaN, which that loop then meets as it did).
            let within = |f, n| {
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(f, c_zero),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(f, n),
                )
            };
            let quiet = _mm256_and_pd(
                _mm256_and_pd(within(f3[0], c_nx), within(f3[1], c_ny)),
                within(f3[2], c_clear),
            );
            clear |= (_mm256_movemask_pd(quiet) as u32) << o;
        }
        // Where each lane is now (as `Lattice::cell_at`: its `floor` and this one agree on
        // every value that decides a bound).
        for l in 0..N {
            if who[l] == usize::MAX || clear >> l & 1 != 0 {
                continue;
            }
            let (fx, fy, fz) = (cell[0][l], cell[1][l], cell[2][l]);
            if fx < 0.0 || fy < 0.0 || fz < 0.0 || fx >= nx || fy >= ny || fz >= nk {
                store!(l, Flight::Left);
                continue;
            }
            let [ix, iy, kz] = [0, 1, 2].map(|a| icell[a][l] as usize);
            let c = lat.index(ix, iy, kz);
            if c < walk.clear_below {
                continue;
            }
            if let Some(vox) = walk.voxel_at(c) {
                let end = Flight::Hit {
                    cell: c,
                    vox,
                    prev: [prev[0][l], prev[1][l], prev[2][l]],
                };
                store!(l, end);
            }
        }
    }
}

/// Moves particle `p` on from where its flight ended (`end`), or, with `None`, from the cell
/// it is walking in: it lands, slides or walks, until it is absorbed, runs off, drains, runs
/// out of this step's budget ([`Next::Done`]), or takes off again ([`Next::Fly`], from
/// `trip.fl`). Its roulettes read and deposit through `soil`.
fn resume<S: Soil>(
    walk: &Walk,
    p: &mut Walker,
    trip: &mut Trip,
    end: Option<Flight>,
    soil: &mut S,
) -> Next {
    let lat = walk.lat;
    let h = lat.h;
    let rng = &mut trip.rng;
    let fl = &mut trip.fl;
    if let Some(end) = end {
        let (cell, vox, prev) = match end {
            Flight::Paused => {
                p.pos = fl.p.map(|x| x as f32);
                p.vel = fl.v.map(|x| x as f32);
                return Next::Done(Fate::Alive);
            }
            Flight::Left => {
                // In front of the face: run-off; behind it: drainage out of the patch.
                return Next::Done(if fl.p[2] < 0.0 {
                    Fate::RunOff
                } else {
                    Fate::Drained
                });
            }
            Flight::Hit { cell, vox, prev } => (cell, vox, prev),
        };
        let m = walk.material[vox] as usize;
        let mp = &walk.params[m];
        let entered = p.flags & ENTERED != 0;
        if !mp.porous {
            if !entered {
                return Next::Done(Fate::RunOff);
            }
            // Inside a crack: slide down along the obstacle.
            return slide_on(walk, p, fl, prev);
        }
        // Landing on a porous surface: ponded intake gives it `tries` entries.
        let n = stochastic_round(walk.tries[m], rng);
        if n == 0 && !entered {
            return Next::Done(Fate::RunOff);
        }
        let n = n.max(1);
        p.flags |= ENTERED;
        if mp.film {
            // Film (iron): deposit or run on; it cannot be entered.
            if soil.soak(walk, vox, m, &mut p.water_l, rng) {
                return Next::Done(Fate::Absorbed);
            }
            return slide_on(walk, p, fl, prev);
        }
        p.tries = n - 1;
        p.flags |= WALKING;
        p.cell = cell as u32;
        // Roulette at the cell it lands in.
        if soil.soak(walk, vox, m, &mut p.water_l, rng) {
            return Next::Done(Fate::Absorbed);
        }
    }

    // Random walk through porous cells.
    loop {
        if trip.hops >= MAX_HOPS_PER_STEP {
            return Next::Done(Fate::Alive);
        }
        trip.hops += 1;
        let c = p.cell as usize;
        let Some(vc) = walk.voxel_at(c) else {
            // The voxel under it fell or moved: fly from here.
            p.flags &= !WALKING;
            let cc = lat.cell_centre(c);
            p.pos = cc.map(|x| x as f32);
            p.vel = [0.0; 3];
            break;
        };
        // The cell's code is its voxel's material + 1 ([`cell_codes`]); the walk reads
        // materials from the codes it has loaded instead of the voxels'.
        let m = walk.code[c] as usize - 1;
        // Conductance of each face neighbour (`Hops::cond`): open (empty) g, film g,
        // porous harmonic mean; none outside the lattice. The six are read without a branch
        // on what they hold, and a neighbour outside the lattice reads the cell itself.
        let (inside, nbs) = face_cells(walk, c);
        let row = &walk.hops.cond[m];
        let mut code = [0u8; 6];
        let mut cond = [0.0f64; 6];
        let mut total = 0.0;
        for k in 0..6 {
            // The walk reads the voxel id of the neighbour it draws: its occupancy, a
            // cache miss more often than not for those a row or a plane away, is fetched
            // meanwhile (those along the row share the cell's line, as a rule).
            if k >= 2 {
                prefetch(&lat.occupancy, nbs[k]);
            }
            code[k] = walk.code[nbs[k]];
            cond[k] = if inside >> k & 1 != 0 {
                row[code[k] as usize & CODE_MASK]
            } else {
                0.0
            };
            // Adding a 0 leaves `total` as it was: the sum of the neighbours that are there.
            total += cond[k];
        }
        if total <= 0.0 {
            p.flags |= STUCK;
            return Next::Done(Fate::Alive);
        }
        let k = draw_direction(&cond, rng.uniform() * total);
        let kind = walk.hops.kind[code[k] as usize & CODE_MASK];
        // The neighbour's material, where it has a voxel.
        let m2 = (code[k] as usize).wrapping_sub(1);
        match kind {
            1 => {
                if p.tries > 0 {
                    // Back out onto the ponded surface: re-enters the same cell.
                    p.tries -= 1;
                    if soil.soak(walk, vc, m, &mut p.water_l, rng) {
                        return Next::Done(Fate::Absorbed);
                    }
                    continue;
                }
                // Leaves into the empty cell as a film flow, under gravity.
                let n = nbs[k];
                let cc = lat.cell_centre(c);
                let nc = lat.cell_centre(n);
                let o = OFFSETS[k];
                p.flags &= !WALKING;
                p.pos = [0, 1, 2].map(|a| (0.5 * (cc[a] + nc[a]) + 0.01 * h * o[a] as f64) as f32);
                p.vel = o.map(|x| (x as f64 * FILM_SPEED_M_S) as f32);
                break;
            }
            2 => {
                let w = lat.occupancy[nbs[k]] as usize;
                if soil.soak(walk, w, m2, &mut p.water_l, rng) {
                    return Next::Done(Fate::Absorbed);
                }
            }
            _ => {
                let n = nbs[k];
                p.cell = n as u32;
                // The next hop reads the codes of n's neighbours; those a row or a plane
                // away are fetched while the roulette runs.
                let (row, plane) = (lat.nx, lat.nx * lat.ny);
                for c in [
                    n + row,
                    n.wrapping_sub(row),
                    n + plane,
                    n.wrapping_sub(plane),
                ] {
                    prefetch(walk.code, c);
                }
                if soil.soak(walk, lat.occupancy[n] as usize, m2, &mut p.water_l, rng) {
                    return Next::Done(Fate::Absorbed);
                }
            }
        }
    }
    if fl.time_left <= 0.0 {
        return Next::Done(Fate::Alive);
    }
    // Takes off from where the walk left it.
    fl.p = p.pos.map(|x| x as f64);
    fl.v = p.vel.map(|x| x as f64);
    Next::Fly
}

/// The direction a hop takes, for conductances `cond` (at least one not 0) and a draw `u` in
/// [0, Σ cond): the first direction k (of the first five) that `u`, less the conductances
/// before it, falls within, else the sixth; then back to the last one with a conductance.
/// Each comparison is the one the loop `while k < 5 && (u >= cond[k] || cond[k] == 0) { u -=
/// cond[k]; k += 1 }` makes, on the same `u`, without a branch on the draw.
#[inline]
fn draw_direction(cond: &[f64; 6], mut u: f64) -> usize {
    let mut stop = 1u32 << 5;
    let mut held = 0u32;
    for (k, &ck) in cond.iter().enumerate() {
        let has = (ck != 0.0) as u32;
        held |= has << k;
        if k < 5 {
            // Not `u < ck`: where either is NaN the loop stops, and so does this.
            #[allow(clippy::neg_cmp_op_on_partial_ord)]
            let within = !(u >= ck);
            stop |= (within as u32 & has) << k;
            u -= ck;
        }
    }
    let first = stop.trailing_zeros();
    (31 - (held & ((2 << first) - 1)).leading_zeros()) as usize
}

/// One particle's fields while it moves ([`resume`]), taken out of the set and put back.
#[derive(Clone, Copy, Debug)]
struct Walker {
    pos: [f32; 3],
    vel: [f32; 3],
    water_l: f64,
    cell: u32,
    tries: u16,
    flags: u8,
}

impl Walker {
    fn take(ps: &ParticleSet, i: usize) -> Walker {
        Walker {
            pos: ps.pos[i],
            vel: ps.vel[i],
            water_l: ps.water_l[i],
            cell: ps.cell[i],
            tries: ps.tries[i],
            flags: ps.flags[i],
        }
    }

    fn put(&self, ps: &mut ParticleSet, i: usize) {
        ps.pos[i] = self.pos;
        ps.vel[i] = self.vel;
        ps.water_l[i] = self.water_l;
        ps.cell[i] = self.cell;
        ps.tries[i] = self.tries;
        ps.flags[i] = self.flags;
    }
}

/// Where a walk's roulettes read and deposit: the saturations themselves ([`Direct`]), or a
/// guess against the saturations at the start of the wave ([`Guess`]), applied later, in
/// particle order, where it read what [`Direct`] would have read ([`apply`]).
trait Soil {
    /// Russian roulette at voxel `v`, of material `m`; when it absorbs, the particle deposits
    /// its water there (`water`, less what fits). Returns whether the particle is used up.
    fn soak(&mut self, walk: &Walk, v: usize, m: usize, water: &mut f64, rng: &mut Rng) -> bool;
}

/// The saturations and the rounding carry of the step, read and written in place; each
/// voxel deposited into is marked.
struct Direct<'a> {
    sat: &'a mut [f32],
    carry: &'a mut f64,
    marks: &'a mut Marks,
}

impl Soil for Direct<'_> {
    #[inline(always)]
    fn soak(&mut self, walk: &Walk, v: usize, m: usize, water: &mut f64, rng: &mut Rng) -> bool {
        if !walk.absorbs(m, self.sat[v], rng) {
            return false;
        }
        *water = walk.deposit_at(m, &mut self.sat[v], *water, self.carry);
        self.marks.set(v);
        *water <= 0.0
    }
}

/// The voxels deposited into in the current wave: a bit each, and their list, to clear them
/// for the next. A guessed roulette at a voxel without a mark read the saturation it has.
struct Marks {
    bits: Vec<u64>,
    list: Vec<u32>,
}

impl Marks {
    fn new(voxels: usize) -> Marks {
        Marks {
            bits: vec![0; voxels.div_ceil(64)],
            list: Vec::new(),
        }
    }

    #[inline]
    fn set(&mut self, v: usize) {
        let (w, b) = (v / 64, 1u64 << (v % 64));
        if self.bits[w] & b == 0 {
            self.bits[w] |= b;
            self.list.push(v as u32);
        }
    }

    #[inline]
    fn has(&self, v: usize) -> bool {
        self.bits[v / 64] >> (v % 64) & 1 != 0
    }

    fn clear(&mut self) {
        for &v in &self.list {
            self.bits[v as usize / 64] = 0;
        }
        self.list.clear();
    }
}

/// One roulette of a guessed walk: at voxel `v`, of material `m`, it drew `u`, absorbed or
/// not, and whether that used the particle up.
#[derive(Clone, Copy, Debug)]
struct Soak {
    v: u32,
    /// The voxel's material.
    m: u8,
    absorbed: bool,
    done: bool,
    u: f64,
}

/// A walk guessed against `sat`, the saturations at the start of its wave, and what the
/// particle itself deposited on the way (`own`). It changes nothing shared; it logs each
/// roulette for [`apply`]. Its carry starts at 0: only whether a deposit used the particle
/// up matters to the walk, and [`apply`] checks that with the real carry.
struct Guess<'a> {
    sat: &'a [f32],
    own: Vec<(u32, f32)>,
    carry: f64,
    log: &'a mut Vec<Soak>,
}

impl Soil for Guess<'_> {
    #[inline(always)]
    fn soak(&mut self, walk: &Walk, v: usize, m: usize, water: &mut f64, rng: &mut Rng) -> bool {
        let read = match self.own.iter().rev().find(|o| o.0 as usize == v) {
            Some(&(_, s)) => s,
            None => self.sat[v],
        };
        let u = rng.uniform();
        let absorbed = walk.absorbs_at(m, read, u);
        let mut done = false;
        if absorbed {
            let mut s = read;
            *water = walk.deposit_at(m, &mut s, *water, &mut self.carry);
            self.own.push((v as u32, s));
            done = *water <= 0.0;
        }
        self.log.push(Soak {
            v: v as u32,
            m: m as u8,
            absorbed,
            done,
            u,
        });
        done
    }
}

/// Applies a guessed walk's roulettes (`log`) in order to `sat` and `carry`, for a particle
/// that started the walk with `water` litres. A roulette draws the same `u` in order as in
/// the guess as long as every roulette before it came out the same. So where each one, at
/// the saturation its voxel has now, absorbs or not as guessed, and each deposit uses the
/// particle up or not as guessed, every draw and turn of the walk is the one [`Direct`]
/// would have made: this returns the water the particle has left. Otherwise it undoes what
/// it applied (`undo` is scratch) and returns `None`. A roulette at a voxel nobody has
/// deposited into in this wave (no mark) read what the voxel has now, so it comes out as
/// guessed without a look; each deposit marks its voxel (a walk undone leaves its marks,
/// which only costs later roulettes a look).
fn apply(
    walk: &Walk,
    log: &[Soak],
    mut water: f64,
    sat: &mut [f32],
    carry: &mut f64,
    marks: &mut Marks,
    undo: &mut Vec<(u32, f32)>,
) -> Option<f64> {
    let carry0 = *carry;
    undo.clear();
    for r in log {
        let (v, m) = (r.v as usize, r.m as usize);
        let mut ok = !marks.has(v) || walk.absorbs_at(m, sat[v], r.u) == r.absorbed;
        if ok && r.absorbed {
            undo.push((r.v, sat[v]));
            water = walk.deposit_at(m, &mut sat[v], water, carry);
            marks.set(v);
            ok = (water <= 0.0) == r.done;
        }
        if !ok {
            for &(v, s) in undo.iter().rev() {
                sat[v as usize] = s;
            }
            *carry = carry0;
            return None;
        }
    }
    Some(water)
}

/// A particle's walk guessed by [`guess_all`]: its fields and trip after it, what it does
/// next, and its roulettes (`log`, a range of its chunk's log).
struct Guessed {
    p: Walker,
    trip: Trip,
    next: Next,
    log: std::ops::Range<usize>,
}

/// Particles per chunk of [`guess_all`].
const GUESS_CHUNK: usize = 32;

/// Guesses the walks of the wave's particles `batch` (their flights ended at `ends`) in
/// parallel, each against `sat` as it is at the start of the wave: per chunk of
/// [`GUESS_CHUNK`], the guesses and their roulettes.
fn guess_all(
    walk: &Walk,
    ps: &ParticleSet,
    trips: &[Trip],
    batch: &[usize],
    ends: &[Option<Flight>],
    sat: &[f32],
) -> Vec<(Vec<Guessed>, Vec<Soak>)> {
    batch
        .par_chunks(GUESS_CHUNK)
        .zip(ends.par_chunks(GUESS_CHUNK))
        .map(|(who, ends)| {
            let mut log = Vec::new();
            let mut own = Vec::new();
            let guesses = who
                .iter()
                .zip(ends)
                .map(|(&i, &end)| {
                    let mut p = Walker::take(ps, i);
                    let mut trip = trips[i].clone();
                    let start = log.len();
                    own.clear();
                    let mut soil = Guess {
                        sat,
                        own: std::mem::take(&mut own),
                        carry: 0.0,
                        log: &mut log,
                    };
                    let next = resume(walk, &mut p, &mut trip, end, &mut soil);
                    own = soil.own;
                    Guessed {
                        p,
                        trip,
                        next,
                        log: start..log.len(),
                    }
                })
                .collect();
            (guesses, log)
        })
        .collect()
}

/// Particle `p`, which flew into an obstacle from `prev`, slides down along it: it flies on
/// from there, or pools (stuck) when the cell below is blocked too.
fn slide_on(walk: &Walk, p: &mut Walker, fl: &mut Flier, prev: [f64; 3]) -> Next {
    fl.p = prev;
    if slide(walk, &mut fl.p, &mut fl.v) {
        return Next::Fly;
    }
    p.flags |= STUCK;
    p.pos = fl.p.map(|x| x as f32);
    Next::Done(Fate::Alive)
}

/// The particles' code of a cell holding `w`: 0 where it holds no voxel or a fallen one,
/// else the voxel's material + 1.
#[inline]
fn cell_code(voxels: &VoxelSet, w: u32) -> u8 {
    if w == EMPTY || voxels.flags[w as usize] & FALLEN != 0 {
        0
    } else {
        voxels.material[w as usize] + 1
    }
}

/// Writes `code`, the particles' code ([`cell_code`]) of every cell: one byte per cell
/// instead of the occupancy, flags and material the walk's neighbour lookups and the
/// flights' hit tests would read.
fn cell_codes(lat: &Lattice, voxels: &VoxelSet, code: &mut Vec<u8>) {
    code.resize(lat.cells(), 0);
    code.par_chunks_mut(CODE_CHUNK)
        .zip(lat.occupancy.par_chunks(CODE_CHUNK))
        .for_each(|(code, occ)| {
            for (c, &w) in code.iter_mut().zip(occ) {
                *c = cell_code(voxels, w);
            }
        });
}

/// Cells per task of [`cell_codes`].
const CODE_CHUNK: usize = 1 << 16;

/// Brings the particles' cell codes up to date for a water stage (which itself changes no
/// occupancy, flag or material): the cells of the logged voxels ([`MoistureState::code_log`])
/// again, or every cell where there are no codes yet (a new or resumed run) or the log is
/// long. Either way each code is [`cell_code`] of its cell now.
fn update_cell_codes(lat: &Lattice, voxels: &VoxelSet, ms: &mut MoistureState) {
    if ms.cell_code.len() != lat.cells() || ms.code_log.len() > lat.cells() / 64 {
        cell_codes(lat, voxels, &mut ms.cell_code);
    } else {
        recode(lat, voxels, &ms.code_log, &mut ms.cell_code);
    }
    ms.code_log.clear();
}

/// Writes the code ([`cell_code`]) of the home cell of each voxel of `log` into `code`.
fn recode(lat: &Lattice, voxels: &VoxelSet, log: &[u32], code: &mut [u8]) {
    for &v in log {
        let c = voxels.cell[v as usize] as usize;
        code[c] = cell_code(voxels, lat.occupancy[c]);
    }
}

/// The cells whose particle code, brought up to date from the log as the next water stage
/// would, differs from the lattice now: none unless a change went unlogged. For tests.
pub fn stale_cell_codes(state: &State) -> usize {
    let (lat, voxels, ms) = (&state.lattice, &state.voxels, &state.moisture);
    if ms.cell_code.len() != lat.cells() {
        return 0;
    }
    let mut code = ms.cell_code.clone();
    recode(lat, voxels, &ms.code_log, &mut code);
    (0..lat.cells())
        .filter(|&c| code[c] != cell_code(voxels, lat.occupancy[c]))
        .count()
}

/// How many planes of the lattice, from the front, hold no voxel.
fn clear_planes(lat: &Lattice) -> usize {
    let plane = lat.nx * lat.ny;
    (0..lat.nk())
        .find(|&kz| {
            lat.occupancy[kz * plane..(kz + 1) * plane]
                .iter()
                .any(|&w| w != EMPTY)
        })
        .unwrap_or(lat.nk())
}

/// The 6 face neighbours of `cell` in `lattice::OFFSETS` order, and a bit each (bit k for
/// the k-th) where it is inside the lattice; a neighbour outside is `cell` itself.
#[inline]
fn face_cells(walk: &Walk, cell: usize) -> (u32, [usize; 6]) {
    let lat = walk.lat;
    let (ix, iy, kz) = lat.coords_by(walk.div, cell);
    let (nx, plane) = (lat.nx, lat.nx * lat.ny);
    let ins = [
        ix + 1 < lat.nx,
        ix > 0,
        iy + 1 < lat.ny,
        iy > 0,
        kz + 1 < lat.nk(),
        kz > 0,
    ];
    let step = [
        1,
        1usize.wrapping_neg(),
        nx,
        nx.wrapping_neg(),
        plane,
        plane.wrapping_neg(),
    ];
    let mut inside = 0u32;
    let mut cells = [cell; 6];
    for k in 0..6 {
        inside |= (ins[k] as u32) << k;
        if ins[k] {
            cells[k] = cell.wrapping_add(step[k]);
        }
    }
    (inside, cells)
}

/// A particle blocked in an empty cell slides down: returns false when the cell below is
/// blocked too (it pools).
fn slide(walk: &Walk, p: &mut [f64; 3], v: &mut [f64; 3]) -> bool {
    let lat = walk.lat;
    let Some(cell) = lat.cell_at(*p) else {
        return true;
    };
    let centre = lat.cell_centre(cell);
    *p = centre;
    *v = [0.0, -FILM_SPEED_M_S, 0.0];
    match lat.neighbour(cell, 3) {
        None => true, // falls out of the bottom
        Some(below) => walk.voxel_at(below).is_none(),
    }
}

#[inline]
fn stochastic_round(x: f64, rng: &mut Rng) -> u16 {
    let f = x.floor();
    let n = f as u16 + if rng.uniform() < x - f { 1 } else { 0 };
    n.min(MAX_TRIES)
}

/// Per-cell quantities of the continuum, by material.
#[derive(Clone, Copy)]
struct Cont {
    theta_s: f64,
    theta_i: f64,
    dtheta: f64,
    d0: f64,
    b: f64,
    porous: bool,
    film: bool,
}

impl Cont {
    /// D(θ_r), m²/s.
    #[inline]
    fn d(&self, r: f64) -> f64 {
        self.d0 * (self.b * r).exp()
    }
    /// Kirchhoff potential Φ(θ_r) = ∫₀^θ_r D dθ_r.
    #[inline]
    fn phi(&self, r: f64) -> f64 {
        if self.b.abs() < 1e-9 {
            self.d0 * r
        } else {
            self.d0 * ((self.b * r).exp() - 1.0) / self.b
        }
    }
    /// Φ from e = e^{B·θ_r}.
    #[inline]
    fn phi_e(&self, e: f64, r: f64) -> f64 {
        if self.b.abs() < 1e-9 {
            self.d0 * r
        } else {
            self.d0 * (e - 1.0) / self.b
        }
    }
    #[inline]
    fn r_of(&self, s: f32) -> f64 {
        (s as f64 * self.theta_s - self.theta_i) / self.dtheta
    }
}

/// Drive of the uptake of a film cell at θ_r = `r_film` from a porous neighbour at `r_p`: the
/// film is in equilibrium at θ_r = min(1, r_p / `FILM_WETTING`), and only takes water up.
#[inline]
fn film_drive(r_p: f64, r_film: f64) -> f64 {
    ((r_p / FILM_WETTING).min(1.0) - r_film).max(0.0)
}

#[inline]
fn harmonic(a: f64, b: f64) -> f64 {
    if a + b > 0.0 {
        2.0 * a * b / (a + b)
    } else {
        0.0
    }
}

fn run_diffusion(state: &mut State, ctx: &StepContext, rain: &FaceRain) {
    let State {
        lattice,
        voxels,
        water,
        moisture,
        ..
    } = state;
    let lat = &*lattice;
    let (nx, ny, nk) = (lat.nx, lat.ny, lat.nk());
    let dims = [nx, ny, nk];
    let plane = nx * ny;
    let h = lat.h;
    let cont: Vec<Cont> = moisture
        .params
        .iter()
        .map(|p| Cont {
            theta_s: p.theta_s,
            theta_i: p.theta_i,
            dtheta: p.delta_theta.max(1e-12),
            d0: p.d0_m2_s,
            b: p.b,
            porous: p.porous,
            film: p.film,
        })
        .collect();
    let q = rain.intensity_mm_h / 3.6e6;
    let raining = q > 0.0 && moisture.area_m2 > 0.0;
    if moisture.cur.len() != lat.cells() {
        moisture.cur = vec![0.0; lat.cells()];
        moisture.next = vec![0.0; lat.cells()];
        moisture.ex = vec![1.0; lat.cells()];
        moisture.cell_mat = vec![NO_WATER; lat.cells()];
    }
    // Landing cells (rain boundary) and their box.
    let mut rain_box: Option<CellBox> = None;
    if raining {
        for (col, &kz) in moisture.landing.iter().enumerate() {
            if kz != u32::MAX {
                rain_box =
                    CellBox::union(rain_box, Some(CellBox::of(col % nx, col / nx, kz as usize)));
            }
        }
    }
    let Some(mut region) = CellBox::union(moisture.wet.map(|b| b.grow(1, dims)), rain_box) else {
        return;
    };
    let occ = &lat.occupancy;
    let material = &voxels.material;
    let flags = &voxels.flags;
    // Material code of the porous voxel homed in cell c (or None).
    let porous_at = |c: usize| -> Option<(usize, usize)> {
        let w = occ[c];
        if w == EMPTY || flags[w as usize] & FALLEN != 0 {
            return None;
        }
        let m = material[w as usize] as usize;
        if cont[m].porous {
            Some((w as usize, m))
        } else {
            None
        }
    };
    let moisture_landing = &moisture.landing;
    // Loads θ_r from the f32 saturation for every cell of `b` (grown by one) not yet loaded.
    let mut loaded: Option<CellBox> = None;
    let mut d_max = 0.0f64;
    let load = |b: CellBox,
                loaded: &mut Option<CellBox>,
                cur: &mut [f64],
                cell_mat: &mut [u8],
                d_max: &mut f64| {
        let b = b.grow(1, dims);
        if let Some(l) = *loaded {
            if (0..3).all(|k| l.lo[k] <= b.lo[k] && l.hi[k] >= b.hi[k]) {
                return;
            }
        }
        let all = CellBox::union(*loaded, Some(b)).expect("box");
        for kz in all.lo[2]..all.hi[2] {
            for iy in all.lo[1]..all.hi[1] {
                for ix in all.lo[0]..all.hi[0] {
                    if loaded.is_some_and(|l| l.contains(ix, iy, kz)) {
                        continue;
                    }
                    let c = ix + nx * (iy + ny * kz);
                    cell_mat[c] = NO_WATER;
                    if let Some((v, m)) = porous_at(c) {
                        let cm = &cont[m];
                        cur[c] = cm.r_of(voxels.saturation[v]);
                        cell_mat[c] = m as u8;
                        // Stability bound from the cells that can change fast: wet ones and
                        // rain cells (a dry cell's own D is below D_s·e^{−B·(1−10⁻⁴)}).
                        let rained = raining && moisture_landing[ix + nx * iy] == kz as u32;
                        if !cm.film && (cur[c] >= WET_THRESHOLD || rained) {
                            *d_max = d_max.max(cm.d(1.0));
                        }
                    }
                }
            }
        }
        *loaded = Some(all);
    };
    load(
        region,
        &mut loaded,
        &mut moisture.cur,
        &mut moisture.cell_mat,
        &mut d_max,
    );

    let landing = &moisture.landing;
    let weight = &moisture.weight;
    let mut landing_d_max = 0.0f64;
    if raining {
        for (col, &kz) in landing.iter().enumerate() {
            if kz != u32::MAX {
                let c = col + plane * kz as usize;
                if let Some((_, m)) = porous_at(c) {
                    if !cont[m].film {
                        landing_d_max = landing_d_max.max(cont[m].d(1.0));
                    }
                }
            }
        }
    }
    let mut t = 0.0;
    let mut accepted_l = 0.0;
    let mut wet = moisture.wet;
    let mut counters = moisture.counters;
    let face_l = h * h * 1000.0;
    while t < ctx.dt * (1.0 - 1e-12) {
        let dts = if d_max > 0.0 {
            (h * h / (14.0 * d_max)).min(ctx.dt - t)
        } else {
            ctx.dt - t
        };
        t += dts;
        let r = region;
        let rg = region.grow(1, dims);
        // e^{B·θ_r} of every cell around the region (D = D₀·e, Φ = D₀·(e − 1)/B).
        {
            let cur = &moisture.cur;
            let cmat = &moisture.cell_mat;
            moisture
                .ex
                .par_chunks_mut(plane)
                .enumerate()
                .filter(|(kz, _)| *kz >= rg.lo[2] && *kz < rg.hi[2])
                .for_each(|(kz, slab)| {
                    for iy in rg.lo[1]..rg.hi[1] {
                        for ix in rg.lo[0]..rg.hi[0] {
                            let c = ix + nx * (iy + ny * kz);
                            let m = cmat[c];
                            if m != NO_WATER {
                                slab[ix + nx * iy] = (cont[m as usize].b * cur[c]).exp();
                            }
                        }
                    }
                });
        }
        let cur = &moisture.cur;
        let ex = &moisture.ex;
        let cmat = &moisture.cell_mat;
        let results: Vec<(f64, f64, Option<CellBox>, f64)> = moisture
            .next
            .par_chunks_mut(plane)
            .enumerate()
            .filter(|(kz, _)| *kz >= r.lo[2] && *kz < r.hi[2])
            .map(|(kz, slab)| {
                let mut acc = 0.0;
                let mut off = 0.0;
                let mut wb: Option<CellBox> = None;
                let mut dm = 0.0f64;
                for iy in r.lo[1]..r.hi[1] {
                    for ix in r.lo[0]..r.hi[0] {
                        let c = ix + nx * (iy + ny * kz);
                        let ri = cur[c];
                        let m = cmat[c] as usize;
                        if m == NO_WATER as usize {
                            slab[ix + nx * iy] = ri;
                            continue;
                        }
                        let cm = &cont[m];
                        let di = cm.d0 * ex[c];
                        let phii = cm.phi_e(ex[c], ri);
                        // Face neighbours, in lattice::OFFSETS order.
                        let nbs = [
                            (ix + 1 < nx).then(|| c + 1),
                            (ix > 0).then(|| c - 1),
                            (iy + 1 < ny).then(|| c + nx),
                            (iy > 0).then(|| c - nx),
                            (kz + 1 < nk).then(|| c + plane),
                            (kz > 0).then(|| c - plane),
                        ];
                        let mut flux = 0.0; // water volume per face area per second, into c
                        for n in nbs.into_iter().flatten() {
                            let mn = cmat[n] as usize;
                            if mn == NO_WATER as usize {
                                continue;
                            }
                            let cn = &cont[mn];
                            let rj = cur[n];
                            flux += if cm.film && cn.film {
                                0.0
                            } else if cm.film {
                                // c is a film, n its porous neighbour.
                                let dn = cn.d0 * ex[n];
                                harmonic(cn.dtheta * dn, cm.dtheta * cn.d0 * cn.b.exp())
                                    * film_drive(rj, ri)
                                    / h
                            } else if cn.film {
                                -harmonic(cm.dtheta * di, cn.dtheta * cm.d0 * cm.b.exp())
                                    * film_drive(ri, rj)
                                    / h
                            } else if ri < WET_THRESHOLD && rj < WET_THRESHOLD {
                                0.0
                            } else if m == mn {
                                cm.dtheta * (cm.phi_e(ex[n], rj) - phii) / h
                            } else {
                                harmonic(cm.dtheta * di, cn.dtheta * cn.d0 * ex[n]) * (rj - ri) / h
                            };
                        }
                        if raining && landing[ix + nx * iy] == kz as u32 {
                            // Rain flux boundary, ponded (θ_r = 1 at the face, half a cell
                            // away) once the surface saturates; the rest runs off.
                            let offered = q * weight[ix + nx * iy] as f64;
                            let pond = if cm.film {
                                (1.0 - ri).max(0.0) * cm.dtheta * h / dts
                            } else {
                                (cm.dtheta * (cm.phi(1.0) - phii) / (0.5 * h)).max(0.0)
                            };
                            let inflow = offered.min(pond);
                            flux += inflow;
                            acc += inflow * dts * face_l;
                            off += offered * dts * face_l;
                        }
                        let rn = ri + dts * flux / (h * cm.dtheta);
                        slab[ix + nx * iy] = rn;
                        if rn >= WET_THRESHOLD {
                            wb = CellBox::union(wb, Some(CellBox::of(ix, iy, kz)));
                            if !cm.film {
                                dm = dm.max(cm.d0 * cm.b.exp());
                            }
                        }
                    }
                }
                (acc, off, wb, dm)
            })
            .collect();
        let mut new_wet = None;
        d_max = landing_d_max;
        for (acc, off, wb, dm) in results {
            d_max = d_max.max(dm);
            accepted_l += acc;
            water.rain_in_l += off;
            water.runoff_l += off - acc;
            new_wet = CellBox::union(new_wet, wb);
        }
        counters.cell_updates += region.cells() as u64;
        counters.substeps += 1;
        let (cur, next) = (&mut moisture.cur, &moisture.next);
        for kz in region.lo[2]..region.hi[2] {
            for iy in region.lo[1]..region.hi[1] {
                let a = region.lo[0] + nx * (iy + ny * kz);
                let b = region.hi[0] + nx * (iy + ny * kz);
                cur[a..b].copy_from_slice(&next[a..b]);
            }
        }
        wet = new_wet;
        if let Some(nr) = CellBox::union(wet.map(|b| b.grow(1, dims)), rain_box) {
            region = nr;
            load(
                region,
                &mut loaded,
                &mut moisture.cur,
                &mut moisture.cell_mat,
                &mut d_max,
            );
        }
    }
    // Write back to the f32 saturation with error diffusion: the rounding residual of one
    // cell goes into the next; what is left at the end stays in the carry.
    let mut e = water.carry_l;
    let mut intended_l = 0.0;
    if let Some(l) = loaded {
        let h3_l = h * h * h * 1000.0;
        for kz in l.lo[2]..l.hi[2] {
            for iy in l.lo[1]..l.hi[1] {
                for ix in l.lo[0]..l.hi[0] {
                    let c = ix + nx * (iy + ny * kz);
                    let Some((v, m)) = porous_at(c) else {
                        continue;
                    };
                    let cm = &cont[m];
                    let s0 = voxels.saturation[v];
                    let r0 = cm.r_of(s0);
                    if moisture.cur[c] == r0 {
                        continue;
                    }
                    let d_l = (moisture.cur[c] - r0) * cm.dtheta * h3_l;
                    intended_l += d_l;
                    let cap = cm.theta_s * h3_l;
                    let want = d_l + e;
                    let s1 = ((s0 as f64 + want / cap).clamp(0.0, 1.0)) as f32;
                    e = want - (s1 as f64 - s0 as f64) * cap;
                    voxels.saturation[v] = s1;
                }
            }
        }
    }
    water.carry_l = e + (accepted_l - intended_l);
    moisture.wet = wet;
    moisture.counters = counters;
}

/// Water held in the wall, litres: Σ s·θ_s·h³ over in-wall voxels, in f64.
pub fn held_l(voxels: &VoxelSet, materials: &MaterialTable, h: f64) -> f64 {
    let n = voxels.len();
    let parts: Vec<f64> = (0..n.div_ceil(SUM_CHUNK))
        .into_par_iter()
        .map(|c| {
            held_in(
                voxels,
                materials,
                h,
                c * SUM_CHUNK..((c + 1) * SUM_CHUNK).min(n),
            )
        })
        .collect();
    parts.iter().fold(0.0, |a, b| a + b)
}

/// Voxels per chunk of the whole-wall sums ([`held_l`], `Simulation::stats`): each chunk is
/// summed in order, then the chunks in order, so the sums do not depend on the thread count.
pub const SUM_CHUNK: usize = 1 << 14;

/// Water held by the voxels `range` in the wall, litres: per run of voxels of one material,
/// θ_s·h³ times the run's Σ s ([`sum_in_wall`]), the runs summed in order.
#[inline]
pub fn held_in(
    voxels: &VoxelSet,
    materials: &MaterialTable,
    h: f64,
    range: std::ops::Range<usize>,
) -> f64 {
    let vol_l = h.powi(3) * 1000.0;
    let mut total = 0.0;
    let mut i = range.start;
    while i < range.end {
        let mat = voxels.material[i];
        let n = voxels.material[i..range.end]
            .iter()
            .position(|&m| m != mat)
            .unwrap_or(range.end - i);
        let run = i..i + n;
        i += n;
        let theta_l = materials.by_code(mat).theta_s * vol_l;
        total += theta_l * sum_in_wall(&voxels.flags[run.clone()], &voxels.saturation[run]);
    }
    total
}

/// Lanes of the whole-wall sums ([`sum_in_wall`]).
pub const SUM_LANES: usize = 4;

/// Σ `x` over the voxels in the wall (not fallen) of a run whose flags are `flags`, in f64:
/// [`SUM_LANES`] partial sums, each in order, then summed in order (loops the compiler
/// vectorises; the same value at any vector width).
#[inline(always)]
pub fn sum_in_wall(flags: &[u8], x: &[f32]) -> f64 {
    let mut acc = [0.0f64; SUM_LANES];
    let (fc, xc) = (flags.chunks_exact(SUM_LANES), x.chunks_exact(SUM_LANES));
    let (fr, xr) = (fc.remainder(), xc.remainder());
    for (f, x) in fc.zip(xc) {
        for k in 0..SUM_LANES {
            acc[k] += if f[k] & FALLEN == 0 { x[k] as f64 } else { 0.0 };
        }
    }
    for (k, (&f, &x)) in fr.iter().zip(xr).enumerate() {
        acc[k] += if f & FALLEN == 0 { x as f64 } else { 0.0 };
    }
    acc.iter().sum()
}

/// Everything the continuum transport (`diffusion` mode) reads at the start of a step, as
/// flat arrays: for re-implementing the same scheme elsewhere (the numpy peer of
/// `deepweather bench --peers`) and comparing it cell by cell.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ContinuumInputs {
    /// Lattice (nx, ny, nk) and spacing h, m; step length dt, s.
    pub dims: [usize; 3],
    pub h: f64,
    pub dt: f64,
    /// Per cell: material code of the porous voxel homed there, or 255 (no water).
    pub cell_mat: Vec<u8>,
    /// Per cell: relative water content θ_r (0 where no water).
    pub theta_r: Vec<f64>,
    /// Per material code: θ_s, θ_i, Δθ (floored at 1e-12), D₀ (m²/s), B, porous, film.
    pub theta_s: Vec<f64>,
    pub theta_i: Vec<f64>,
    pub delta_theta: Vec<f64>,
    pub d0_m2_s: Vec<f64>,
    pub b: Vec<f64>,
    pub porous: Vec<bool>,
    pub film: Vec<bool>,
    /// Per face column ix + nx·iy: kz of the first cell holding a voxel (u32::MAX: none)
    /// and the rain weight.
    pub landing: Vec<u32>,
    pub weight: Vec<f32>,
    /// Rain flux through the face, m/s, and whether it rains on the patch.
    pub q_m_s: f64,
    pub raining: bool,
    /// Wet region of the last step: [lo, hi) per axis (x, y, kz).
    pub wet: Option<CellBox>,
}

/// The inputs of the continuum transport for the step at `time_s` (see [`ContinuumInputs`]).
pub fn continuum_inputs(state: &mut State, scene: &Scene, time_s: f64) -> ContinuumInputs {
    let (_, phase) = crate::climate::phase_at(&scene.climate, time_s);
    let rain = face_rain(phase, &scene.rain);
    refresh_geometry(state);
    let (lat, v, ms) = (&state.lattice, &state.voxels, &state.moisture);
    let mut out = ContinuumInputs {
        dims: [lat.nx, lat.ny, lat.nk()],
        h: lat.h,
        dt: scene.simulation.dt,
        cell_mat: vec![NO_WATER; lat.cells()],
        theta_r: vec![0.0; lat.cells()],
        landing: ms.landing.clone(),
        weight: ms.weight.clone(),
        q_m_s: rain.intensity_mm_h / 3.6e6,
        raining: rain.intensity_mm_h > 0.0 && ms.area_m2 > 0.0,
        wet: ms.wet,
        ..Default::default()
    };
    for p in &ms.params {
        out.theta_s.push(p.theta_s);
        out.theta_i.push(p.theta_i);
        out.delta_theta.push(p.delta_theta.max(1e-12));
        out.d0_m2_s.push(p.d0_m2_s);
        out.b.push(p.b);
        out.porous.push(p.porous);
        out.film.push(p.film);
    }
    for (c, &w) in lat.occupancy.iter().enumerate() {
        if w == EMPTY || v.flags[w as usize] & FALLEN != 0 {
            continue;
        }
        let m = v.material[w as usize] as usize;
        if ms.params[m].porous {
            out.cell_mat[c] = m as u8;
            out.theta_r[c] = (v.saturation[w as usize] as f64 * out.theta_s[m] - out.theta_i[m])
                / out.delta_theta[m];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Simulation;

    /// A small plaster-on-brick wall in light rain.
    const TINY: &str = r#"
[patch]
size = [0.03, 0.04, 0.02]
h = 0.002
air_margin = 0.006
[[layers]]
material = "lime_plaster"
thickness = 0.006
[[layers]]
material = "brick"
thickness = 0.014
[[climate.phases]]
duration_h = 1.0
rain_mm_h = 10.0
[simulation]
dt = 1.0
steps = 1
"#;

    fn tiny() -> Simulation {
        Simulation::new(Scene::from_toml_str(TINY, &[]).expect("scene"), 0).expect("simulation")
    }

    /// The exposed porous voxels in the wall and each raining column's frontmost plane, by a
    /// scan of every voxel and of every column front to back.
    fn geometry_by_scan(st: &State) -> (Vec<u32>, Vec<u32>) {
        let (v, ms, lat) = (&st.voxels, &st.moisture, &st.lattice);
        let exposed = (0..v.len() as u32)
            .filter(|&i| {
                let f = v.flags[i as usize];
                f & EXPOSED != 0
                    && f & FALLEN == 0
                    && ms.params[v.material[i as usize] as usize].porous
            })
            .collect();
        let mut landing = vec![u32::MAX; lat.nx * lat.ny];
        for (col, l) in landing.iter_mut().enumerate() {
            if ms.weight.get(col).copied().unwrap_or(0.0) <= 0.0 {
                continue;
            }
            let (ix, iy) = (col % lat.nx, col / lat.nx);
            *l = (0..lat.nk())
                .find(|&kz| {
                    let w = lat.occupancy[lat.index(ix, iy, kz)];
                    w != EMPTY && v.flags[w as usize] & FALLEN == 0
                })
                .map_or(u32::MAX, |kz| kz as u32);
        }
        (exposed, landing)
    }

    #[test]
    fn the_geometry_refreshed_is_that_of_a_full_scan() {
        let scene = Scene::from_toml_str(crate::preset("small-wall").unwrap(), &[]).unwrap();
        let mut sim = Simulation::new(scene, 0).unwrap();
        sim.step();
        sim.step();
        let st = &mut sim.state;
        // As the water stage: the geometry refreshed, then the log taken in by the codes.
        let check = |st: &mut State, what: &str| {
            refresh_geometry(st);
            st.moisture.code_log.clear();
            let (exposed, landing) = geometry_by_scan(st);
            assert!(
                !exposed.is_empty() && landing.iter().any(|&l| l != u32::MAX),
                "{what}"
            );
            assert_eq!(st.moisture.exposed, exposed, "{what}: exposed voxels");
            assert_eq!(st.moisture.landing, landing, "{what}: landing planes");
        };
        check(st, "generated");
        // As the falling stage: the voxels leave their cells, and the flags of those around
        // are brought up to date (newly exposed voxels).
        let fall = |st: &mut State, who: &[u32]| {
            let mut emptied = Vec::new();
            for &w in who {
                let c = st.voxels.cell[w as usize] as usize;
                st.voxels.flags[w as usize] |= FALLEN;
                st.lattice.occupancy[c] = EMPTY;
                emptied.push(c);
            }
            crate::generator::refresh_exposed(&st.lattice, &mut st.voxels, &emptied);
            st.moisture.code_log.extend_from_slice(who);
            st.events.fallen_voxels += who.len() as u64;
        };
        // Many voxels fall (among them frontmost and exposed ones), others turn to rust or
        // iron: more than the columns can take one by one.
        let n = st.voxels.len() as u32;
        let exposed_before = (0..n as usize)
            .filter(|&i| st.voxels.flags[i] & EXPOSED != 0)
            .count();
        fall(st, &(0..n).step_by(7).collect::<Vec<_>>());
        let newly = (0..n as usize)
            .filter(|&i| st.voxels.flags[i] & (EXPOSED | FALLEN) == EXPOSED)
            .count();
        assert!(
            newly > exposed_before,
            "the falls expose voxels that were inside"
        );
        for i in (3..n).step_by(11) {
            st.voxels.material[i as usize] =
                [MaterialId::Rust, MaterialId::Iron][i as usize % 2] as u8;
            st.moisture.code_log.push(i);
        }
        check(st, "many fallen and converted");
        // A few changes, column by column: a new exposed voxel in front of the wall, ...
        let lat = &st.lattice;
        let plane = lat.nx * lat.ny;
        let raining: Vec<usize> = (0..plane)
            .filter(|&c| st.moisture.weight.get(c).copied().unwrap_or(0.0) > 0.0)
            .collect();
        let col = *raining
            .iter()
            .find(|&&c| lat.occupancy[c] == EMPTY)
            .expect("a raining column with an empty front cell");
        let id = st
            .voxels
            .push(MaterialId::LimePlaster, col as u32, [0.0; 3]);
        st.voxels.flags[id as usize] |= EXPOSED;
        st.lattice.occupancy[col] = id;
        st.moisture.code_log.push(id);
        st.events.created_voxels += 1;
        check(st, "created");
        assert_eq!(st.moisture.landing[col], 0);
        assert_eq!(st.moisture.exposed.last(), Some(&id));
        // ... then it and the frontmost voxels of two other columns fall.
        let mut fell = vec![id];
        for &c in raining.iter().filter(|&&c| c != col).step_by(97).take(2) {
            let kz = st.moisture.landing[c] as usize;
            fell.push(st.lattice.occupancy[c + kz * plane]);
        }
        let before = st.moisture.landing.clone();
        fall(st, &fell);
        check(st, "a few fallen");
        let moved = (0..plane)
            .filter(|&c| st.moisture.landing[c] != before[c])
            .count();
        assert_eq!(moved, 3);
    }

    /// The walk over `st` with its cell codes `codes`, each material holding `cap_l` litres.
    fn walk_of<'a>(st: &'a State, codes: &'a mut Vec<u8>, cap_l: f64) -> Walk<'a> {
        cell_codes(&st.lattice, &st.voxels, codes);
        let lat = &st.lattice;
        Walk {
            lat,
            material: &st.voxels.material,
            code: codes,
            params: &st.moisture.params,
            tables: &st.moisture.tables,
            cap_l: [cap_l; MATERIAL_COUNT],
            tries: [1.0; MATERIAL_COUNT],
            dt: 1.0,
            clear_below: clear_planes(lat) * lat.nx * lat.ny,
            hops: Hops::new(&st.moisture.params),
            div: lat.coord_div(),
        }
    }

    /// A guessed walk is applied only where, at the saturations now, every roulette comes
    /// out as guessed and every deposit uses the particle up or not as guessed; otherwise
    /// nothing it applied stays.
    #[test]
    fn a_guess_is_applied_only_where_it_is_the_walk_in_order() {
        let mut sim = tiny();
        let st = &mut sim.state;
        let mut sat = st.voxels.saturation.clone();
        let mut codes = Vec::new();
        let walk = walk_of(st, &mut codes, 1e-3);
        let porous: Vec<usize> = (0..sat.len())
            .filter(|&v| walk.params[walk.material[v] as usize].porous)
            .take(2)
            .collect();
        let (v, w) = (porous[0], porous[1]);
        let soak = |v: usize, absorbed: bool, done: bool| Soak {
            v: v as u32,
            m: walk.material[v],
            absorbed,
            done,
            u: 0.0,
        };
        let mut undo = Vec::new();
        let mut carry = 0.0;
        let mut marks = Marks::new(sat.len());
        // Earlier particles of the wave left `v` at `sv` and `w` at `sw`.
        let mut apply_to = |log: &[Soak], sv: f32, sw: f32, carry: &mut f64| {
            sat[v] = sv;
            sat[w] = sw;
            marks.set(v);
            marks.set(w);
            let left = apply(&walk, log, 1e-4, &mut sat, carry, &mut marks, &mut undo);
            (left, sat[v], sat[w])
        };
        // Absorbed and used up at s = 0.2: a tenth of the voxel.
        let (left, sv, _) = apply_to(&[soak(v, true, true)], 0.2, 0.0, &mut carry);
        assert_eq!(left, Some(0.0));
        assert!((sv - 0.3).abs() < 1e-6, "{sv}");
        // The same guess where an earlier particle nearly filled the voxel: the deposit
        // overflows, so the particle goes on; not the guessed walk.
        let c0 = carry;
        let (left, sv, _) = apply_to(&[soak(v, true, true)], 0.95, 0.0, &mut carry);
        assert_eq!((left, sv, carry), (None, 0.95, c0));
        // A roulette guessed not to absorb, where the voxel absorbs the draw now.
        let (left, _, _) = apply_to(&[soak(v, false, false)], 0.2, 0.0, &mut carry);
        assert_eq!(left, None);
        // A saturated voxel absorbs nothing, as guessed.
        let (left, _, _) = apply_to(&[soak(v, false, false)], 1.0, 0.0, &mut carry);
        assert_eq!(left, Some(1e-4));
        // An overflow as guessed, then a roulette that comes out otherwise: the first
        // deposit is undone.
        let log = [soak(v, true, false), soak(w, false, false)];
        let (left, sv, sw) = apply_to(&log, 0.95, 0.2, &mut carry);
        assert_eq!((left, sv, sw, carry), (None, 0.95, 0.2, c0));
        let log = [soak(v, true, false), soak(w, true, true)];
        let (left, sv, sw) = apply_to(&log, 0.95, 0.2, &mut carry);
        assert_eq!((left, sv), (Some(0.0), 1.0));
        assert!((sw - 0.25).abs() < 1e-6, "{sw}");
        // Where nobody deposited in this wave the guess read what is there: no look (a
        // look would absorb the draw at s = 0.2).
        marks.clear();
        sat[v] = 0.2;
        let mut c = 0.0;
        let left = apply(
            &walk,
            &[soak(v, false, false)],
            1e-4,
            &mut sat,
            &mut c,
            &mut marks,
            &mut undo,
        );
        assert_eq!(left, Some(1e-4));
    }

    /// The loop the hop's draw replaced: the direction it takes for conductances `cond`.
    fn draw_by_loop(cond: &[f64; 6], mut u: f64) -> usize {
        let mut k = 0;
        while k < 5 && (u >= cond[k] || cond[k] == 0.0) {
            u -= cond[k];
            k += 1;
        }
        while cond[k] == 0.0 {
            k -= 1;
        }
        k
    }

    #[test]
    fn a_hop_draws_the_direction_the_loop_drew() {
        let mut rng = Rng::new(7, Stream::Walk, 0, 0);
        let mut drawn = [0usize; 6];
        for case in 0..200_000 {
            // Conductances of a few sizes, some 0 (no neighbour there), at least one not.
            let mut cond = [0.0f64; 6];
            for c in cond.iter_mut() {
                *c = match (rng.uniform() * 4.0) as u32 {
                    0 => 0.0,
                    1 => 1e-9 * (1.0 + rng.uniform()),
                    2 => 2e-9,
                    _ => 3e-7 * rng.uniform(),
                };
            }
            if cond.iter().all(|&c| c == 0.0) {
                cond[case % 6] = 1e-9;
            }
            let total: f64 = cond.iter().sum();
            // Draws across [0, total), and on the edges between directions.
            let mut edges = vec![0.0, total * (1.0 - f64::EPSILON), rng.uniform() * total];
            let mut run = 0.0;
            for &c in &cond {
                run += c;
                edges.push(run);
                edges.push(run * (1.0 - f64::EPSILON));
            }
            for u in edges {
                let k = draw_direction(&cond, u);
                assert_eq!(k, draw_by_loop(&cond, u), "cond {cond:?}, u {u}");
                assert!(
                    cond[k] != 0.0,
                    "a direction without a conductance: {cond:?}, u {u}"
                );
                drawn[k] += 1;
            }
        }
        assert!(drawn.iter().all(|&n| n > 10_000), "{drawn:?}");
    }

    /// The lane-parallel flight gives every flier the bits the one-at-a-time flight gives
    /// it: same end, position, velocity, time left and substeps, over holes in the wall,
    /// fliers out of time or substeps, at rest, fast, and leaving the lattice on every side.
    #[test]
    fn lanes_fly_the_bits_of_the_single_flight() {
        #[cfg(target_arch = "x86_64")]
        if !is_x86_feature_detected!("avx") {
            return;
        }
        let mut sim = tiny();
        let mut rng = Rng::new(7, Stream::Walk, 0, 0);
        let st = &mut sim.state;
        let lat = &mut st.lattice;
        for c in 0..lat.occupancy.len() {
            if rng.uniform() < 0.3 {
                lat.occupancy[c] = EMPTY;
            }
        }
        let mut codes = Vec::new();
        let walk = walk_of(st, &mut codes, 0.0);
        let lat = walk.lat;
        let ext = [
            lat.nx as f64 * lat.h,
            lat.ny as f64 * lat.h,
            lat.nk() as f64 * lat.h,
        ];
        let zero = lat.margin as f64 * lat.h;
        let mut fliers: Vec<Flier> = (0..3000)
            .map(|k| {
                let mut u = || rng.uniform();
                let p = [u() * ext[0], u() * ext[1], u() * ext[2] - zero];
                let speed = match k % 4 {
                    0 => 0.0,
                    1 => 0.3,
                    2 => 3.0,
                    _ => 40.0,
                };
                let v = [
                    (u() - 0.5) * speed,
                    (u() - 0.5) * speed,
                    (u() - 0.3) * speed,
                ];
                let time_left = match k % 7 {
                    0 => 0.0,
                    1 => -1.0,
                    _ => u() * 0.2,
                };
                let flights = if k % 11 == 0 {
                    MAX_FLIGHT_SUBSTEPS - (k as u32 % 3)
                } else {
                    0
                };
                Flier {
                    p,
                    v,
                    time_left,
                    flights,
                }
            })
            .collect();
        let mut single = fliers.clone();
        let one: Vec<Flight> = single.iter_mut().map(|f| fly(&walk, f)).collect();
        let mut ends = vec![Flight::Paused; fliers.len()];
        // SAFETY: the CPU has AVX (checked above).
        unsafe { fly_lanes(&walk, &mut fliers, &mut ends) };
        let bits = |f: &Flier| {
            (
                f.p.map(f64::to_bits),
                f.v.map(f64::to_bits),
                f.time_left.to_bits(),
                f.flights,
            )
        };
        let mut kinds = [0; 3];
        for k in 0..fliers.len() {
            assert_eq!(ends[k], one[k], "flier {k}");
            assert_eq!(bits(&fliers[k]), bits(&single[k]), "flier {k}");
            kinds[match one[k] {
                Flight::Paused => 0,
                Flight::Left => 1,
                Flight::Hit { .. } => 2,
            }] += 1;
        }
        assert!(
            kinds.iter().all(|&n| n > 100),
            "every ending met: {kinds:?}"
        );
    }
}
