//! Materials from measured data (DESIGN §5): sorptivity S, capillary water content θ_s,
//! initial water content θ_i and the diffusivity exponent B give
//!
//! - the continuum parameters of paper Eq. 4 with D = D₀·exp(B·θ_r): the sorptivity constant
//!   c(B) = S / (Δθ·√D_s), D_s = D₀·e^B, computed numerically for any B (Philip's
//!   flux–concentration iteration, checked against Parlange's closed form);
//! - the particle parameters: the absorption curve of the Russian roulette (paper Eq. 6,
//!   oriented so that fuller voxels absorb less; or a power curve (1 − s)^n), fitted per B so
//!   that the particle profile matches the Eq. 4 profile, and the walk constant c_w that sets
//!   the ponded intake rate q_p of a surface cell so that the particle sorptivity equals S.
//!
//! Derivation of the particle intake (docs/MODEL.md, "Water"): a particle entering a wet
//! zone of depth ℓ reaches the wetting front before walking back out with probability ≈ h/ℓ
//! (gambler's ruin), so a surface offered water at the rate q_p takes up di/dt = c_w·q_p·h·Δθ/i,
//! i.e. i = √(2·c_w·h·Δθ·q_p)·√t: the sorptivity law, with q_p = S² / (2·c_w·h·Δθ).

use serde::Serialize;
use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use crate::material::MaterialParams;
use crate::rng::{Rng, Stream};

/// 1 mm/min^½ in m/s^½.
pub const MM_MIN05: f64 = 1.0e-3 / 7.745_966_692_414_834;

/// Parlange's approximation S² = Δθ²·∫₀¹ (1 + θ_r)·D dθ_r for D = D_s·e^{B(θ_r − 1)}, as the
/// dimensionless S / (Δθ·√D_s) (closed form).
pub fn parlange_constant(b: f64) -> f64 {
    if b < 1e-6 {
        return 1.5f64.sqrt();
    }
    let e = (-b).exp();
    let i0 = (1.0 - e) / b;
    let i1 = 1.0 / b - (1.0 - e) / (b * b);
    (i0 + i1).sqrt()
}

/// The exact sorptivity constant c(B) = S / (Δθ·√D_s) of Eq. 4 with exponential diffusivity,
/// from Philip's flux–concentration iteration of the Boltzmann-transformed equation
/// λ(θ_r) = 2∫_{θ_r}^1 D*(u) / F(u) du, F(u) = ∫₀^u λ, S* = ∫₀¹ λ dθ_r (D* = D/D_s).
/// Also returns λ(θ_r) on the grid (the similarity profile x = λ·√(D_s·t)).
pub fn similarity_solution(b: f64) -> (f64, Vec<f64>, Vec<f64>) {
    // Grid in θ_r, refined at both ends (u = (1 − cos πk/N)/2).
    let n = 2000usize;
    let u: Vec<f64> = (0..=n)
        .map(|k| 0.5 * (1.0 - (std::f64::consts::PI * k as f64 / n as f64).cos()))
        .collect();
    let d: Vec<f64> = u.iter().map(|&x| (b * (x - 1.0)).exp()).collect();
    let mut lam: Vec<f64> = u
        .iter()
        .map(|&x| parlange_constant(b) * (1.0 - x))
        .collect();
    let mut s_prev = 0.0;
    for _ in 0..500 {
        // F(u) = ∫₀^u λ (trapezoid).
        let mut f = vec![0.0; n + 1];
        for k in 1..=n {
            f[k] = f[k - 1] + 0.5 * (lam[k] + lam[k - 1]) * (u[k] - u[k - 1]);
        }
        // λ(u_k) = 2∫_{u_k}^1 D/F: midpoint values of D/F on each interval (F > 0 there).
        let mut new = vec![0.0; n + 1];
        for k in (0..n).rev() {
            let fm = 0.5 * (f[k] + f[k + 1]);
            let fm = if k == 0 { f[1] * 0.5 } else { fm };
            let dm = 0.5 * (d[k] + d[k + 1]);
            new[k] = new[k + 1] + 2.0 * dm / fm.max(1e-300) * (u[k + 1] - u[k]);
        }
        for k in 0..=n {
            lam[k] = 0.5 * lam[k] + 0.5 * new[k];
        }
        let s: f64 = (1..=n)
            .map(|k| 0.5 * (lam[k] + lam[k - 1]) * (u[k] - u[k - 1]))
            .sum();
        if (s - s_prev).abs() < 1e-12 * s {
            s_prev = s;
            break;
        }
        s_prev = s;
    }
    (s_prev, u, lam)
}

/// c(B) = S / (Δθ·√D_s) (cached).
pub fn sorptivity_constant(b: f64) -> f64 {
    static CACHE: OnceLock<Mutex<HashMap<u64, f64>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(&c) = cache.lock().expect("cache").get(&b.to_bits()) {
        return c;
    }
    let c = similarity_solution(b).0;
    cache.lock().expect("cache").insert(b.to_bits(), c);
    c
}

/// The Russian-roulette absorption probability as a function of the voxel saturation s:
/// 1 at s = 0, 0 at s = 1, decreasing (fuller voxels absorb less; saturated never absorb).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum AbsorptionCurve {
    /// Paper Eq. 6 oriented and normalised: P(s) = (σ(s) − σ(1)) / (σ(0) − σ(1)),
    /// σ(s) = 1 / (1 + e^{k·(s − s0)}).
    Sigmoid { k: f64, s0: f64 },
    /// P(s) = (1 − s^m)^n: m = 1 is the power curve (1 − s)^n of DESIGN §5 (closer to the
    /// Eq. 4 profile than a symmetric sigmoid); m > 1 keeps absorbing until nearer saturation.
    Power { m: f64, n: f64 },
}

impl AbsorptionCurve {
    /// Absorption probability at saturation `s`.
    pub fn eval(&self, s: f64) -> f64 {
        let s = s.clamp(0.0, 1.0);
        match *self {
            AbsorptionCurve::Sigmoid { k, s0 } => {
                let sig = |x: f64| 1.0 / (1.0 + (k * (x - s0)).exp());
                ((sig(s) - sig(1.0)) / (sig(0.0) - sig(1.0))).clamp(0.0, 1.0)
            }
            AbsorptionCurve::Power { m, n } => (1.0 - s.powf(m)).powf(n),
        }
    }

    /// A lookup table of `ABSORPTION_TABLE` entries over s ∈ [0, 1] (last entry, s = 1, is 0).
    pub fn table(&self) -> Vec<f32> {
        (0..ABSORPTION_TABLE)
            .map(|i| {
                if i + 1 == ABSORPTION_TABLE {
                    0.0
                } else {
                    self.eval(i as f64 / (ABSORPTION_TABLE - 1) as f64) as f32
                }
            })
            .collect()
    }
}

/// Entries of the absorption lookup table.
pub const ABSORPTION_TABLE: usize = 1025;

/// Particle water per voxel capacity used in the calibration runs.
pub const CALIBRATION_QUANTUM: f64 = 1.0 / 16.0;

/// The candidate absorption curves of the fit.
pub fn candidate_curves() -> Vec<AbsorptionCurve> {
    let mut c: Vec<AbsorptionCurve> = Vec::new();
    for &m in &[1.0, 1.5] {
        for &n in &[3.0, 4.0, 5.0, 6.0, 8.0] {
            c.push(AbsorptionCurve::Power { m, n });
        }
    }
    for &(k, s0) in &[(10.0, 0.5), (10.0, 0.3), (12.0, 0.2)] {
        c.push(AbsorptionCurve::Sigmoid { k, s0 });
    }
    c
}

/// Result of a mean-field 1-D walk of the particle scheme (walk units: cell = 1, Δθ = 1).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct WalkRun {
    /// Saturation of each layer at the end.
    pub profile: Vec<f64>,
    /// (water offered, uptake) samples, in cell units.
    pub uptake: Vec<(f64, f64)>,
}

/// A mean-field 1-D version of the particle walk (the 3-D walk of `water.rs` on a laterally
/// uniform column): each particle (water `quantum` of a layer's capacity) enters layer 0 and
/// hops deeper or shallower with probability 1/6 each, sideways (same layer) with 4/6; at every
/// cell it visits, Russian roulette with `curve` decides absorption; a hop out of layer 0
/// returns it to the surface (lost). `offered` particles in all.
pub fn walk_1d(
    curve: &AbsorptionCurve,
    quantum: f64,
    offered: usize,
    layers: usize,
    seed: u64,
) -> WalkRun {
    let table = curve.table();
    let p_abs = |s: f64| -> f64 {
        let x = s.clamp(0.0, 1.0) * (ABSORPTION_TABLE - 1) as f64;
        table[x as usize] as f64
    };
    let mut s = vec![0.0f64; layers];
    let mut uptake = Vec::new();
    let mut total = 0.0;
    let sample_every = (offered / 64).max(1);
    for p in 0..offered {
        let mut rng = Rng::new(seed, Stream::Walk, 0, p as u64);
        let mut z = 0usize;
        let mut w = quantum;
        loop {
            // Roulette at the cell being visited.
            if rng.uniform() < p_abs(s[z]) {
                let room = 1.0 - s[z];
                let put = w.min(room);
                s[z] += put;
                total += put;
                w -= put;
                if w <= 1e-12 {
                    break;
                }
            }
            let u = rng.below(6);
            if u == 0 {
                if z == 0 {
                    break; // back out of the face
                }
                z -= 1;
            } else if u == 1 && z + 1 < layers {
                z += 1;
            }
        }
        if (p + 1) % sample_every == 0 {
            uptake.push(((p + 1) as f64 * quantum, total));
        }
    }
    WalkRun { profile: s, uptake }
}

/// Least-squares line y = a + b·x; returns (a, b, R²).
pub fn linear_fit(x: &[f64], y: &[f64]) -> (f64, f64, f64) {
    let n = x.len() as f64;
    if x.len() < 2 {
        return (0.0, 0.0, 0.0);
    }
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let syy: f64 = y.iter().map(|b| (b - my) * (b - my)).sum();
    let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let a = my - b * mx;
    let r2 = if syy > 0.0 && sxx > 0.0 {
        sxy * sxy / (sxx * syy)
    } else {
        0.0
    };
    (a, b, r2)
}

/// θ_r of the Eq. 4 similarity profile at similarity depth `lam` (x / √(D_s·t)).
pub fn similarity_theta(u: &[f64], lam: &[f64], x: f64) -> f64 {
    // λ decreases with u: find the u where λ(u) = x.
    if x <= lam[lam.len() - 1] {
        return 1.0;
    }
    if x >= lam[0] {
        return 0.0;
    }
    let mut lo = 0usize;
    let mut hi = lam.len() - 1;
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if lam[mid] > x {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let t = (lam[lo] - x) / (lam[lo] - lam[hi]).max(1e-300);
    u[lo] + t * (u[hi] - u[lo])
}

/// The particle scheme's fit for one B.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct WalkFit {
    /// Absorption curve that best matches the Eq. 4 profile.
    pub curve: AbsorptionCurve,
    /// Walk constant c_w of i² = 2·c_w·h·Δθ·q_p·t.
    pub c_walk: f64,
    /// NRMSE of the mean-field particle profile against the similarity profile.
    pub profile_nrmse: f64,
}

fn evaluate_curve(curve: &AbsorptionCurve, b: f64, u: &[f64], lam: &[f64]) -> (f64, f64) {
    let quantum = CALIBRATION_QUANTUM;
    let layers = 64;
    let offered = (24.0 * 24.0 / quantum) as usize; // uptake ≈ 16–24 layers
    let run = walk_1d(curve, quantum, offered, layers, 0x5eed ^ b.to_bits());
    // Walk constant from uptake² = 2·c_w·offered (cell units, Δθ = 1, h = 1).
    let tail: Vec<&(f64, f64)> = run.uptake.iter().skip(run.uptake.len() / 4).collect();
    let x: Vec<f64> = tail.iter().map(|p| p.0.sqrt()).collect();
    let y: Vec<f64> = tail.iter().map(|p| p.1).collect();
    let (_, slope, _) = linear_fit(&x, &y);
    let c_walk = slope * slope / 2.0;
    // Profile against the similarity solution with the same uptake:
    // x = λ·√(D_s t), uptake = c(B)·√(D_s t) ⇒ √(D_s t) = uptake / c(B).
    let c_b = sorptivity_constant(b);
    let total: f64 = run.profile.iter().sum();
    let scale = total / c_b;
    let mut se = 0.0;
    let mut count = 0.0;
    for (j, &sj) in run.profile.iter().enumerate() {
        let depth = j as f64 + 0.5;
        let th = similarity_theta(u, lam, depth / scale);
        if sj > 1e-9 || th > 1e-3 {
            se += (sj - th) * (sj - th);
            count += 1.0;
        }
    }
    let nrmse = if count > 0.0 {
        (se / count).sqrt()
    } else {
        1.0
    };
    (c_walk, nrmse)
}

/// The fitted absorption curve and walk constant for exponent B (cached per B).
pub fn walk_fit(b: f64) -> WalkFit {
    static CACHE: OnceLock<Mutex<HashMap<u64, WalkFit>>> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
    if let Some(&f) = cache.lock().expect("cache").get(&b.to_bits()) {
        return f;
    }
    let (_, u, lam) = similarity_solution(b);
    let mut best: Option<WalkFit> = None;
    for curve in candidate_curves() {
        let (c_walk, nrmse) = evaluate_curve(&curve, b, &u, &lam);
        if best.is_none_or(|f| nrmse < f.profile_nrmse) {
            best = Some(WalkFit {
                curve,
                c_walk,
                profile_nrmse: nrmse,
            });
        }
    }
    let f = best.expect("candidates");
    cache.lock().expect("cache").insert(b.to_bits(), f);
    f
}

/// Everything derived for one material, in SI units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct MoistureParams {
    /// Sorptivity S, mm/min^½ (input).
    pub s_mm_min05: f64,
    /// Sorptivity S, m/s^½.
    pub s_m_s05: f64,
    /// θ_s, θ_i (inputs), Δθ = θ_s − θ_i.
    pub theta_s: f64,
    pub theta_i: f64,
    pub delta_theta: f64,
    /// Exponent B (input).
    pub b: f64,
    /// c(B) = S / (Δθ·√D_s) (exact, numerical).
    pub sorptivity_constant: f64,
    /// Parlange's closed-form approximation of c(B), for comparison.
    pub parlange_constant: f64,
    /// D at saturation, m²/s.
    pub d_s_m2_s: f64,
    /// D₀ = D_s·e^{−B}, m²/s.
    pub d0_m2_s: f64,
    /// Walk conductance g = D_s·Δθ, m²/s: hops between neighbours are chosen in proportion to
    /// the harmonic mean of the two cells' g.
    pub conductance_m2_s: f64,
    /// Fitted absorption curve and walk constant.
    pub walk: WalkFit,
    /// Ponded intake rate of one surface cell, m/s: q_p = S² / (2·c_w·h·Δθ).
    pub intake_m_s: f64,
    /// q_p in mm/h.
    pub intake_mm_h: f64,
    /// Lattice spacing the intake was derived for, m.
    pub h_m: f64,
    /// Whether the material holds water at all (θ_s > 0).
    pub porous: bool,
    /// A porous material with S = 0 (iron): holds a surface film that particles or the
    /// continuum deposit into, but conducts no water onward.
    pub film: bool,
}

/// Derives the continuum and particle parameters of a material for lattice spacing `h`.
pub fn derive(p: &MaterialParams, h: f64) -> MoistureParams {
    let b = p.diffusivity_exponent_b;
    let dtheta = (p.theta_s - p.theta_i).max(0.0);
    let s = p.sorptivity_mm_min05 * MM_MIN05;
    let porous = p.theta_s > 0.0;
    let film = porous && (s <= 0.0 || dtheta <= 0.0);
    let c_b = sorptivity_constant(b);
    let walk = walk_fit(b);
    let (d_s, intake) = if porous && !film {
        let sqrt_ds = s / (c_b * dtheta);
        (sqrt_ds * sqrt_ds, s * s / (2.0 * walk.c_walk * h * dtheta))
    } else {
        (0.0, 0.0)
    };
    MoistureParams {
        s_mm_min05: p.sorptivity_mm_min05,
        s_m_s05: s,
        theta_s: p.theta_s,
        theta_i: p.theta_i,
        delta_theta: dtheta,
        b,
        sorptivity_constant: c_b,
        parlange_constant: parlange_constant(b),
        d_s_m2_s: d_s,
        d0_m2_s: d_s * (-b).exp(),
        conductance_m2_s: d_s * dtheta,
        walk,
        intake_m_s: intake,
        intake_mm_h: intake * 3.6e6,
        h_m: h,
        porous,
        film,
    }
}
