//! Materials: the voxel types of paper §4.1 and DESIGN §3, with physical parameters.
//!
//! Every parameter carries its unit in its name and a source in `docs/MODEL.md`.
//! Defaults are literature values for the material class; a scene may override any
//! of them under `[materials.NAME]`.

use serde::{Deserialize, Serialize};

/// Identifier of a voxel material, stored as one byte per voxel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum MaterialId {
    LimePlaster = 0,
    CementPlaster = 1,
    Brick = 2,
    Mortar = 3,
    Concrete = 4,
    Iron = 5,
    Lead = 6,
    Wood = 7,
    Rust = 8,
    Ice = 9,
    Space = 10,
    Fixed = 11,
}

/// Number of materials.
pub const MATERIAL_COUNT: usize = 12;

impl MaterialId {
    /// All materials in id order.
    pub const ALL: [MaterialId; MATERIAL_COUNT] = [
        MaterialId::LimePlaster,
        MaterialId::CementPlaster,
        MaterialId::Brick,
        MaterialId::Mortar,
        MaterialId::Concrete,
        MaterialId::Iron,
        MaterialId::Lead,
        MaterialId::Wood,
        MaterialId::Rust,
        MaterialId::Ice,
        MaterialId::Space,
        MaterialId::Fixed,
    ];

    /// The snake_case name used in scene files, stats columns and glTF materials.
    pub fn name(self) -> &'static str {
        match self {
            MaterialId::LimePlaster => "lime_plaster",
            MaterialId::CementPlaster => "cement_plaster",
            MaterialId::Brick => "brick",
            MaterialId::Mortar => "mortar",
            MaterialId::Concrete => "concrete",
            MaterialId::Iron => "iron",
            MaterialId::Lead => "lead",
            MaterialId::Wood => "wood",
            MaterialId::Rust => "rust",
            MaterialId::Ice => "ice",
            MaterialId::Space => "space",
            MaterialId::Fixed => "fixed",
        }
    }

    /// Looks a material up by its scene-file name (`plaster` is lime plaster).
    pub fn from_name(name: &str) -> Option<MaterialId> {
        if name == "plaster" {
            return Some(MaterialId::LimePlaster);
        }
        MaterialId::ALL.iter().copied().find(|m| m.name() == name)
    }

    /// The material with byte code `code`.
    pub fn from_u8(code: u8) -> Option<MaterialId> {
        MaterialId::ALL.get(code as usize).copied()
    }

    /// Index into per-material tables.
    #[inline]
    pub fn index(self) -> usize {
        self as usize
    }

    /// Whether the material is drawn in meshes (a cavity is not).
    pub fn is_visible(self) -> bool {
        self != MaterialId::Space
    }

    /// Comma-separated list of the scene-file names, for error messages.
    pub fn names_list() -> String {
        MaterialId::ALL
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// Physical parameters of one material. Units are in the field names; sources are in
/// `docs/MODEL.md` (section "Materials").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaterialParams {
    /// Bulk density, kg/m³.
    pub density_kg_m3: f64,
    /// Open porosity, volume fraction (0–1).
    pub porosity: f64,
    /// Capillary (free-uptake) water content θ_s, volume fraction (0–1). The water a voxel
    /// holds when its saturation `s` is 1 is θ_s·h³.
    pub theta_s: f64,
    /// Initial water content θ_i, volume fraction, at most θ_s.
    pub theta_i: f64,
    /// Sorptivity S, mm/min^½ (Hall & Hoff 2011).
    pub sorptivity_mm_min05: f64,
    /// Exponent B of the exponential hydraulic diffusivity D = D₀·exp(B·θ_r), dimensionless.
    pub diffusivity_exponent_b: f64,
    /// Young's modulus E, Pa.
    pub young_modulus_pa: f64,
    /// Direct tensile strength f_t, Pa. Break strain is f_t / E.
    pub tensile_strength_pa: f64,
    /// For reaction products: volume of product per volume of reactant (rust 2–6.5, ice 1.0907).
    pub expansion_ratio: f64,
    /// Heat-independent drying: fraction of the held water an exposed voxel loses per hour
    /// in a dry phase, 1/h.
    pub drying_rate_per_h: f64,
}

impl Default for MaterialParams {
    fn default() -> Self {
        MaterialParams {
            density_kg_m3: 2000.0,
            porosity: 0.0,
            theta_s: 0.0,
            theta_i: 0.0,
            sorptivity_mm_min05: 0.0,
            diffusivity_exponent_b: 7.0,
            young_modulus_pa: 1.0e10,
            tensile_strength_pa: 1.0e6,
            expansion_ratio: 1.0,
            drying_rate_per_h: 0.0,
        }
    }
}

impl MaterialParams {
    /// Break strain ε_b = f_t / E (DESIGN §7), dimensionless.
    pub fn break_strain(&self) -> f64 {
        self.tensile_strength_pa / self.young_modulus_pa
    }

    /// Whether the material holds water.
    pub fn is_porous(&self) -> bool {
        self.theta_s > 0.0
    }
}

/// Default parameters of `material`, from the literature (see `docs/MODEL.md`).
pub fn default_params(material: MaterialId) -> MaterialParams {
    let p = |density_kg_m3: f64,
             porosity: f64,
             theta_s: f64,
             sorptivity_mm_min05: f64,
             young_modulus_pa: f64,
             tensile_strength_pa: f64| MaterialParams {
        density_kg_m3,
        porosity,
        theta_s,
        theta_i: 0.0,
        sorptivity_mm_min05,
        diffusivity_exponent_b: 7.0,
        young_modulus_pa,
        tensile_strength_pa,
        expansion_ratio: 1.0,
        drying_rate_per_h: if theta_s > 0.0 { 0.05 } else { 0.0 },
    };
    match material {
        // Lime plaster: θ_s ≈ 0.3 mineral plaster (DESIGN §5), S 0.5–1.5 mm/min^½ (lime
        // mortar, Hall & Hoff 2011), E ≈ 2 GPa and f_t ≈ 0.3 MPa (Lanas et al. 2004).
        MaterialId::LimePlaster => p(1600.0, 0.32, 0.30, 1.0, 2.0e9, 0.3e6),
        // Cement plaster: S 0.26–0.39 mm/min^½ (DESIGN §5), E ≈ 10 GPa, f_t ≈ 1.2 MPa.
        MaterialId::CementPlaster => p(1900.0, 0.22, 0.20, 0.3, 1.0e10, 1.2e6),
        // Fired clay brick: θ_s ≈ 0.19, S 0.5–1.5 (Hall & Hoff 2011), E 5–20 GPa,
        // f_t ≈ 3 MPa (≈ 1/10 of compressive strength, EN 1996-1-1 class values).
        MaterialId::Brick => p(1800.0, 0.28, 0.19, 1.0, 1.0e10, 3.0e6),
        // Lime mortar: S 0.5–1.5, E 1–5 GPa, f_t 0.2–0.5 MPa (Lanas et al. 2004).
        MaterialId::Mortar => p(1700.0, 0.30, 0.25, 1.0, 3.0e9, 0.4e6),
        // Concrete C25/30: θ_s ≈ 0.14, S 0.01–0.2 (DESIGN §5), E_cm 31 GPa, f_ctm 2.6 MPa
        // (EN 1992-1-1 Table 3.1).
        MaterialId::Concrete => p(2300.0, 0.15, 0.14, 0.1, 3.1e10, 2.6e6),
        // Iron/mild steel: E 200 GPa, f_t ≈ 400 MPa. Holds only a surface film of water
        // (θ_s 0.02, a modelling choice so that "saturated iron" is defined, paper §4.3.2).
        MaterialId::Iron => MaterialParams {
            theta_s: 0.02,
            drying_rate_per_h: 0.05,
            ..p(7870.0, 0.0, 0.0, 0.0, 2.0e11, 4.0e8)
        },
        // Lead: E 16 GPa, f_t ≈ 18 MPa; does not react in this model.
        MaterialId::Lead => p(11340.0, 0.0, 0.0, 0.0, 1.6e10, 1.8e7),
        // Softwood across the grain is weaker; along the grain E ≈ 10 GPa, f_t ≈ 40 MPa.
        MaterialId::Wood => p(500.0, 0.6, 0.5, 0.5, 1.0e10, 4.0e7),
        // Rust (iron oxides/hydroxides): R = 3 by default (2–6.5 for real oxides, DESIGN §6),
        // a weak, porous product: E ≈ 0.5 GPa, f_t ≈ 0.1 MPa (Caré et al. 2008 report
        // 0.1–2 GPa for corrosion products).
        MaterialId::Rust => MaterialParams {
            expansion_ratio: 3.0,
            ..p(3600.0, 0.3, 0.2, 0.5, 5.0e8, 1.0e5)
        },
        // Ice: density 917 kg/m³, 9.07 % larger than the water it came from (ρ_w/ρ_i − 1),
        // E ≈ 9 GPa, f_t ≈ 1 MPa (Petrovic 2003).
        MaterialId::Ice => MaterialParams {
            expansion_ratio: 1.0907,
            ..p(917.0, 0.0, 0.0, 0.0, 9.0e9, 1.0e6)
        },
        // A cavity: holds water in its whole volume, carries no load.
        MaterialId::Space => p(1.2, 1.0, 1.0, 10.0, 1.0e5, 1.0e3),
        // The junction with the rest of the building: never moves.
        MaterialId::Fixed => p(2000.0, 0.0, 0.0, 0.0, 3.0e10, 1.0e9),
    }
}

/// The table of parameters for every material of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct MaterialTable {
    params: [MaterialParams; MATERIAL_COUNT],
}

impl Default for MaterialTable {
    fn default() -> Self {
        MaterialTable {
            params: MaterialId::ALL.map(default_params),
        }
    }
}

impl MaterialTable {
    /// Parameters of `material`.
    #[inline]
    pub fn get(&self, material: MaterialId) -> &MaterialParams {
        &self.params[material.index()]
    }

    /// Mutable parameters of `material`.
    pub fn get_mut(&mut self, material: MaterialId) -> &mut MaterialParams {
        &mut self.params[material.index()]
    }

    /// Parameters by byte code.
    #[inline]
    pub fn by_code(&self, code: u8) -> &MaterialParams {
        &self.params[code as usize]
    }
}
