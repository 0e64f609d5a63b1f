//! Stage 2 — reactions: saturated iron → rust, saturated space below 0 °C → ice, ice lenses,
//! frost damage (paper §4.3.2, DESIGN §6).
//!
//! Volumes are counted in voxel volumes h³. A *product* voxel (rust or ice) has growth g (the
//! volume it occupies now) and energy e (the volume it will still produce); g + e is its
//! product volume, and the stages keep Σ(g + e) over products equal to what the reactants
//! allow ([`ReactionState::rust_budget`], [`ReactionState::ice_budget`]):
//!
//! - **Corrosion.** An iron voxel with s ≥ `mechanics.reaction_saturation` becomes a rust
//!   voxel (a corroding iron/rust mix, with rust's stiffness) with g = 1 and e = R − 1, where
//!   R is rust's `expansion_ratio` (default 3). While it holds water it corrodes at the
//!   penetration rate p (`mechanics.corrosion_rate_um_per_year`) × the time acceleration ×
//!   min(1, s/reaction_saturation): per step a fraction Δf = p·dt·a·min(1, s/s_r)/h of its
//!   iron corrodes and Δg = (R − 1)·Δf moves from e to g.
//!   Corrosion binds `mechanics.corrosion_water_l_per_l` litres of water per litre of iron,
//!   taken from the voxel's own water (as far as it holds any). Rust keeps its springs to rust
//!   and iron but loses those to the host (no tensile bond; it pushes through contact).
//! - **Freezing.** Below 0 °C (the climate phase's `temperature_c`) a `space` voxel with
//!   s ≥ max(reaction_saturation, 1/R_ice) freezes: ice of g = R_ice·s (R_ice = 1.0907,
//!   ρ_w/ρ_i); a cavity holding less water than 1/R_ice of its volume freezes without
//!   pressing on its walls and is not converted.
//! - **Ice lenses.** While frozen, each ice voxel draws a fraction
//!   `mechanics.ice_lens_rate_per_h`·dt of the water of each wet porous face neighbour (split
//!   among that neighbour's ice neighbours) and grows by R_ice times the water drawn.
//! - **Frost damage.** While frozen, porous voxels with s ≥ `mechanics.critical_saturation`
//!   (Fagerlund's S_crit, 0.9) are flagged `FROST_DAMAGED`: their springs' stiffness and break
//!   strain are multiplied by `mechanics.frost_damage_factor`. Below S_crit nothing happens.
//! - **Thaw.** At 0 °C or above, ice melts back to `space` holding the water it came from (up
//!   to the cavity's capacity; the excess drains).
//!
//! Water ledger (DESIGN §5): water bound by corrosion and water frozen into ice is added to
//! `state.water.reacted_l`; melt water returned to a voxel is subtracted again, and melt water
//! beyond a cavity's capacity moves from `reacted_l` to `drained_l`. Converting iron to rust
//! keeps the voxel's water volume (its saturation is rescaled by θ_s,iron/θ_s,rust).
//! Corrosion time is accelerated by `simulation.time_acceleration`; freezing, ice-lens suction
//! and frost damage run in simulated time.

use crate::material::MaterialId;
use crate::sim::StepContext;
use crate::state::State;
use crate::voxel::{FALLEN, FROST_DAMAGED};
use rayon::prelude::*;

/// Seconds in a (Julian) year.
const YEAR_S: f64 = 365.25 * 86400.0;

/// Bookkeeping of the reactions.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReactionState {
    /// Whether the candidate lists were built.
    pub initialised: bool,
    /// Iron voxels not yet converted.
    pub iron: Vec<u32>,
    /// Space voxels (freezing candidates).
    pub space: Vec<u32>,
    /// Product voxels (rust, ice) made by reactions or growth, ascending.
    pub products: Vec<u32>,
    /// Whether the last step was below 0 °C.
    pub frozen: bool,
    /// Freeze–thaw cycles: transitions from ≥ 0 °C to < 0 °C.
    pub freeze_thaw_cycles: u64,
    /// Iron voxels converted to rust.
    pub iron_converted: u64,
    /// Rust volume the reactants allow, voxel volumes: R × iron converted.
    pub rust_budget: f64,
    /// Ice volume the water frozen allows, voxel volumes: R_ice × water frozen − melted.
    pub ice_budget: f64,
    /// Porous voxels damaged by frost.
    pub frost_damaged: u64,
}

fn is_donor(m: u8) -> bool {
    matches!(
        MaterialId::from_u8(m),
        Some(
            MaterialId::LimePlaster
                | MaterialId::CementPlaster
                | MaterialId::Brick
                | MaterialId::Mortar
                | MaterialId::Concrete
                | MaterialId::Wood
                | MaterialId::Space
        )
    )
}

/// Runs the reactions stage for one step.
pub fn run(state: &mut State, ctx: &StepContext) {
    let mp = &ctx.scene.mechanics;
    let mats = ctx.materials;
    let State {
        lattice,
        voxels,
        water,
        solver,
        reactions: rs,
        moisture,
        ..
    } = state;
    let vx = voxels;
    if !rs.initialised {
        rs.initialised = true;
        for v in 0..vx.len() {
            match vx.material[v] {
                m if m == MaterialId::Iron as u8 => rs.iron.push(v as u32),
                m if m == MaterialId::Space as u8 => rs.space.push(v as u32),
                _ => {}
            }
        }
    }
    let h = lattice.h;
    let vol_l = h * h * h * 1000.0;
    let s_react = mp.reaction_saturation as f32;
    let rust = mats.get(MaterialId::Rust);
    let r_rust = rust.expansion_ratio.max(1.0);
    let r_ice = mats.get(MaterialId::Ice).expansion_ratio.max(1.0);
    let theta_iron = mats.get(MaterialId::Iron).theta_s;
    let theta_rust = rust.theta_s;
    let live = |flags: u8| flags & FALLEN == 0;

    // Corrosion of rust voxels that still hold iron and are wet.
    let df = mp.corrosion_rate_um_per_year * 1e-6 / YEAR_S
        * ctx.dt
        * ctx.scene.simulation.time_acceleration
        / h;
    for &v in &rs.products {
        let v = v as usize;
        if !vx.saturation[v].is_finite() {
            solver.report_nonfinite("reactions", ctx.step, v as u32);
            vx.saturation[v] = 0.0;
            continue;
        }
        if vx.material[v] != MaterialId::Rust as u8
            || vx.energy[v] <= 0.0
            || !live(vx.flags[v])
            || vx.saturation[v] <= 0.0
        {
            continue;
        }
        // The rate follows the moisture at the steel: full at s ≥ reaction_saturation,
        // proportional below it (corrosion in porous media slows as the pores dry).
        let wet = (vx.saturation[v] / s_react).min(1.0) as f64;
        let dg = ((r_rust - 1.0) * df * wet).min(vx.energy[v] as f64) as f32;
        vx.growth[v] += dg;
        vx.energy[v] -= dg;
        if vx.energy[v] < 0.0 {
            vx.energy[v] = 0.0;
        }
        let corroded = dg as f64 / (r_rust - 1.0);
        if theta_rust > 0.0 {
            let held = vx.saturation[v] as f64 * theta_rust;
            let bound = (mp.corrosion_water_l_per_l * corroded).min(held);
            vx.saturation[v] = ((held - bound) / theta_rust) as f32;
            // Book what the f32 field actually lost, so rounding never breaks the ledger.
            water.reacted_l += (held - vx.saturation[v] as f64 * theta_rust) * vol_l;
        }
        solver.grown.push(v as u32);
    }

    // Saturated iron starts to corrode.
    let mut converted = Vec::new();
    let mut bad = Vec::new();
    rs.iron.retain(|&v| {
        let vi = v as usize;
        if !vx.saturation[vi].is_finite() {
            bad.push(v);
            return true;
        }
        if vx.material[vi] != MaterialId::Iron as u8 || vx.flags[vi] & FALLEN != 0 {
            return false;
        }
        if vx.saturation[vi] >= s_react && live(vx.flags[vi]) {
            converted.push(v);
            return false;
        }
        true
    });
    for &v in &bad {
        // A non-finite saturation (from upstream) is reported and quarantined as dry.
        solver.report_nonfinite("reactions", ctx.step, v);
        vx.saturation[v as usize] = 0.0;
    }
    moisture.code_log.extend_from_slice(&converted);
    for &v in &converted {
        let vi = v as usize;
        vx.material[vi] = MaterialId::Rust as u8;
        vx.growth[vi] = 1.0;
        vx.energy[vi] = (r_rust - 1.0) as f32;
        if theta_rust > 0.0 {
            // The water volume is kept; what the f32 field cannot hold exactly (rounding, or
            // any excess over the rust's capacity) is booked as reacted.
            let held = vx.saturation[vi] as f64 * theta_iron;
            vx.saturation[vi] = (held / theta_rust).min(1.0) as f32;
            water.reacted_l += (held - vx.saturation[vi] as f64 * theta_rust) * vol_l;
        }
        rs.iron_converted += 1;
        rs.rust_budget += r_rust;
        solver.seeds.push(v);
        crate::springs::debond_rust(lattice, vx, solver, v);
    }
    add_products(&mut rs.products, &converted);

    let t = ctx.phase.temperature_c;
    if t < 0.0 {
        if !rs.frozen {
            rs.frozen = true;
            rs.freeze_thaw_cycles += 1;
        }
        // Saturated cavities freeze.
        let theta_space = mats.get(MaterialId::Space).theta_s;
        let s_freeze = s_react.max((1.0 / (r_ice * theta_space.max(1e-9))) as f32);
        let mut frozen_now = Vec::new();
        rs.space.retain(|&v| {
            let vi = v as usize;
            if vx.material[vi] != MaterialId::Space as u8 || vx.flags[vi] & FALLEN != 0 {
                return false;
            }
            if vx.saturation[vi] >= s_freeze && live(vx.flags[vi]) {
                frozen_now.push(v);
                return false;
            }
            true
        });
        moisture.code_log.extend_from_slice(&frozen_now);
        for &v in &frozen_now {
            let vi = v as usize;
            let w = vx.saturation[vi] as f64 * theta_space;
            let g = (r_ice * w).max(1.0);
            vx.material[vi] = MaterialId::Ice as u8;
            vx.growth[vi] = g as f32;
            vx.energy[vi] = 0.0;
            vx.saturation[vi] = 0.0;
            water.reacted_l += w * vol_l;
            rs.ice_budget += vx.growth[vi] as f64;
            solver.grown.push(v);
            solver.seeds.push(v);
        }
        add_products(&mut rs.products, &frozen_now);

        // Ice lenses: ice draws water from wet porous face neighbours.
        let f = (mp.ice_lens_rate_per_h * ctx.dt / 3600.0).min(1.0);
        if f > 0.0 {
            let ice: Vec<u32> = rs
                .products
                .iter()
                .copied()
                .filter(|&v| {
                    vx.material[v as usize] == MaterialId::Ice as u8 && live(vx.flags[v as usize])
                })
                .collect();
            let donor_of = |c: usize| -> Option<usize> {
                let w = lattice.occupancy[c];
                if w == crate::lattice::EMPTY {
                    return None;
                }
                let w = w as usize;
                (is_donor(vx.material[w]) && live(vx.flags[w]) && vx.saturation[w] > 0.0)
                    .then_some(w)
            };
            let ice_neighbours = |d: usize| -> usize {
                (0..6)
                    .filter(|&k| {
                        lattice
                            .neighbour_voxel(vx.cell[d] as usize, k)
                            .map(|w| {
                                vx.material[w as usize] == MaterialId::Ice as u8
                                    && live(vx.flags[w as usize])
                            })
                            .unwrap_or(false)
                    })
                    .count()
            };
            let mut gains: Vec<(u32, f64)> = Vec::with_capacity(ice.len());
            let mut donors: Vec<u32> = Vec::new();
            for &v in &ice {
                let mut gain = 0.0;
                for k in 0..6 {
                    if let Some(c) = lattice.neighbour(vx.cell[v as usize] as usize, k) {
                        if let Some(d) = donor_of(c) {
                            let n = ice_neighbours(d).max(1) as f64;
                            let held =
                                vx.saturation[d] as f64 * mats.by_code(vx.material[d]).theta_s;
                            gain += f * held / n;
                            donors.push(d as u32);
                        }
                    }
                }
                if gain > 0.0 {
                    gains.push((v, gain));
                }
            }
            donors.sort_unstable();
            donors.dedup();
            for &d in &donors {
                let d = d as usize;
                let theta = mats.by_code(vx.material[d]).theta_s;
                let held = vx.saturation[d] as f64 * theta;
                let lost = f * held;
                vx.saturation[d] = ((held - lost) / theta) as f32;
            }
            for &(v, w) in &gains {
                let dg = (r_ice * w) as f32;
                vx.growth[v as usize] += dg;
                rs.ice_budget += dg as f64;
                water.reacted_l += w * vol_l;
                solver.grown.push(v);
            }
        }

        // Frost damage above the critical saturation.
        let s_crit = mp.critical_saturation as f32;
        let damaged: Vec<u32> = (0..vx.len() as u32)
            .into_par_iter()
            .with_min_len(4096)
            .filter(|&v| {
                let v = v as usize;
                let m = vx.material[v];
                vx.flags[v] & (FROST_DAMAGED | FALLEN) == 0
                    && m != MaterialId::Space as u8
                    && is_donor(m)
                    && vx.saturation[v] >= s_crit
            })
            .collect();
        for &v in &damaged {
            vx.flags[v as usize] |= FROST_DAMAGED;
            solver.seeds.push(v);
        }
        rs.frost_damaged += damaged.len() as u64;
    } else if rs.frozen {
        // Thaw: ice melts back to water-filled cavities.
        rs.frozen = false;
        let theta_space = mats.get(MaterialId::Space).theta_s.max(1e-9);
        let mut melted = Vec::new();
        for &v in &rs.products {
            let vi = v as usize;
            if vx.material[vi] != MaterialId::Ice as u8 || vx.flags[vi] & FALLEN != 0 {
                continue;
            }
            let g = (vx.growth[vi] + vx.energy[vi]) as f64;
            rs.ice_budget -= g;
            let w = g / r_ice;
            let s = (w / theta_space).min(1.0);
            let kept = s * theta_space;
            water.reacted_l -= w * vol_l;
            water.drained_l += (w - kept) * vol_l;
            vx.material[vi] = MaterialId::Space as u8;
            vx.saturation[vi] = s as f32;
            vx.growth[vi] = 1.0;
            vx.energy[vi] = 0.0;
            solver.grown.push(v);
            solver.seeds.push(v);
            melted.push(v);
        }
        rs.products
            .retain(|&v| vx.material[v as usize] != MaterialId::Space as u8);
        moisture.code_log.extend_from_slice(&melted);
        rs.space.extend_from_slice(&melted);
        rs.space.sort_unstable();
    }
}

/// Adds `new` to the ascending product list.
pub fn add_products(products: &mut Vec<u32>, new: &[u32]) {
    if new.is_empty() {
        return;
    }
    products.extend_from_slice(new);
    products.sort_unstable();
    products.dedup();
}
