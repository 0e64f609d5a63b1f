//! Scenes: the TOML description of a wall patch, its climate and the run (docs/SCENES.md).
//!
//! Parsing goes TOML text → `toml::Table` → `--set` overrides applied → typed `Scene`
//! (unknown keys and wrong types rejected with their key path) → `Scene::validate`
//! (ranges, geometry). Every error names the key path, the value and what is allowed.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use crate::error::SceneError;
use crate::material::{MaterialId, MaterialParams, MaterialTable};

/// The wall patch: its size, the lattice spacing and its placement in a building.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PatchParams {
    /// Width (x), height (y) and thickness (z, into the wall) of the patch, m.
    pub size: [f64; 3],
    /// Lattice spacing (voxel edge) h, m.
    pub h: f64,
    /// Air in front of the exterior face that pushed-out material can move into, m.
    pub air_margin: f64,
    /// Where the patch's exterior bottom-left corner lies in building coordinates, m.
    pub origin: [f64; 3],
    /// Outward normal of the exterior face in building coordinates (unit vector).
    pub normal: [f64; 3],
    /// Up direction of the patch in building coordinates (unit vector, ⟂ normal).
    pub up: [f64; 3],
}

impl Default for PatchParams {
    fn default() -> Self {
        PatchParams {
            size: [0.3, 0.3, 0.1],
            h: 0.005,
            air_margin: 0.03,
            origin: [0.0; 3],
            normal: [0.0, 0.0, 1.0],
            up: [0.0, 1.0, 0.0],
        }
    }
}

/// One layer of the wall, from the exterior inward.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LayerParams {
    /// A material name, or `masonry` for bricks in mortar laid as `[masonry]` says.
    pub material: String,
    /// Thickness, m.
    pub thickness: f64,
}

/// Brick bond patterns.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Bond {
    /// Stretchers, each course offset by half a brick.
    Running,
    /// Stretchers with every joint aligned.
    Stack,
    /// Alternating headers and stretchers within each course.
    Flemish,
}

/// Masonry: how a `masonry` layer is laid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MasonryParams {
    /// Brick length along x (stretcher face), m.
    pub brick_length: f64,
    /// Brick height along y, m.
    pub brick_height: f64,
    /// Brick width along z (into the wall), m.
    pub brick_width: f64,
    /// Mortar joint thickness, m.
    pub joint: f64,
    /// Bond pattern.
    pub bond: Bond,
    /// Material of the units.
    pub brick_material: String,
    /// Material of the joints.
    pub mortar_material: String,
    /// Bricks are laid only for y in [y_min, y_max], m; the rest of the layer is `fill_material`.
    pub y_min: f64,
    /// Upper end of the brickwork, m (a large value means the top of the patch).
    pub y_max: f64,
    /// Material of the masonry layer outside [y_min, y_max].
    pub fill_material: String,
}

impl Default for MasonryParams {
    fn default() -> Self {
        MasonryParams {
            brick_length: 0.3,
            brick_height: 0.1,
            brick_width: 0.15,
            joint: 0.01,
            bond: Bond::Running,
            brick_material: "brick".into(),
            mortar_material: "mortar".into(),
            y_min: 0.0,
            y_max: 1.0e9,
            fill_material: "lime_plaster".into(),
        }
    }
}

/// Axis of a pipe.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    X,
    Y,
}

/// Something embedded in the layers: a pipe, a rebar grid or a cavity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InsertParams {
    /// A pipe (iron or lead) along x or y with a hollow interior of `space`.
    Pipe {
        /// `iron` or `lead`.
        #[serde(default = "default_iron")]
        material: String,
        /// Axis of the pipe.
        #[serde(default = "default_axis_x")]
        axis: Axis,
        /// Outer diameter, m.
        outer_diameter: f64,
        /// Wall thickness, m (the interior is a `space` cavity).
        wall_thickness: f64,
        /// Centre of the pipe's cross-section: [y, z] for an x pipe, [x, z] for a y pipe, m.
        /// Omit it and give `count` to place pipes at random from the seed.
        #[serde(default)]
        position: Option<[f64; 2]>,
        /// Number of pipes placed at random (depth range `depth_range`), when `position` is absent.
        #[serde(default)]
        count: Option<u32>,
        /// Depths between which random pipes' centres are drawn, m; default: where they fit.
        #[serde(default)]
        depth_range: Option<[f64; 2]>,
    },
    /// A grid of reinforcing bars along x and y.
    Rebar {
        #[serde(default = "default_iron")]
        material: String,
        /// Bar diameter, m.
        diameter: f64,
        /// Centre-to-centre spacing, m.
        spacing: f64,
        /// Concrete cover: depth of the bars' exterior surface, m.
        cover: f64,
    },
    /// A box-shaped cavity of `space`.
    Cavity {
        /// Lower corner [x, y, z], m.
        min: [f64; 3],
        /// Upper corner [x, y, z], m.
        max: [f64; 3],
    },
}

fn default_iron() -> String {
    "iron".into()
}
fn default_axis_x() -> Axis {
    Axis::X
}

/// Faces of the patch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Hash, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Face {
    Front,
    Back,
    Left,
    Right,
    Bottom,
    Top,
}

/// The fixed boundary: where the patch joins the rest of the building.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BoundaryParams {
    /// Faces whose outermost voxel layer is fixed.
    pub fixed: Vec<Face>,
}

impl Default for BoundaryParams {
    fn default() -> Self {
        BoundaryParams {
            fixed: vec![Face::Back, Face::Left, Face::Right, Face::Bottom, Face::Top],
        }
    }
}

/// One climate phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhaseParams {
    /// Duration, h.
    pub duration_h: f64,
    /// Rain intensity on a horizontal surface, mm/h (= L m⁻² h⁻¹).
    pub rain_mm_h: f64,
    /// Direction the drops travel, patch axes (z into the wall); normalised on use.
    pub rain_direction: [f64; 3],
    /// Wind speed, m/s; when > 0, driving rain per ISO 15927-3 replaces `rain_direction`.
    pub wind_speed_m_s: f64,
    /// Angle between the wind direction and the wall normal, degrees (0 = straight at the wall).
    pub wind_angle_deg: f64,
    /// Air temperature, °C.
    pub temperature_c: f64,
}

impl Default for PhaseParams {
    fn default() -> Self {
        PhaseParams {
            duration_h: 1.0,
            rain_mm_h: 10.0,
            rain_direction: [0.0, -1.0, 1.0],
            wind_speed_m_s: 0.0,
            wind_angle_deg: 0.0,
            temperature_c: 15.0,
        }
    }
}

/// The climate: phases played in order and repeated.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClimateParams {
    pub phases: Vec<PhaseParams>,
}

impl Default for ClimateParams {
    fn default() -> Self {
        ClimateParams {
            phases: vec![PhaseParams::default()],
        }
    }
}

/// Shape of the rain area on the exterior face.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RainShape {
    Face,
    Rect,
    Ellipse,
    Mask,
}

/// Rain particles and where they fall.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RainParams {
    /// Particles spawned per simulated second (`nps` of paper Eq. 5).
    pub particles_per_s: f64,
    /// Rain area shape on the exterior face.
    pub shape: RainShape,
    /// For `rect` and `ellipse`: [x0, y0, x1, y1] bounding box on the face, m.
    pub rect: [f64; 4],
    /// For `mask`: a greyscale PNG scaled to the face (white = full rain).
    pub mask: String,
    /// Drop speed, m/s (raindrops fall at 2–9 m/s).
    pub speed_m_s: f64,
}

impl Default for RainParams {
    fn default() -> Self {
        RainParams {
            particles_per_s: 500.0,
            shape: RainShape::Face,
            rect: [0.0, 0.0, 1.0e9, 1.0e9],
            mask: String::new(),
            speed_m_s: 5.0,
        }
    }
}

/// Moisture transport modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    /// Rain particles with a random walk and Russian roulette (the paper's method).
    Particles,
    /// A deterministic solver of paper Eq. 4 with exponential diffusivity.
    Diffusion,
}

/// The run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimulationParams {
    /// Simulated time per step, s.
    pub dt: f64,
    /// Number of steps of a run.
    pub steps: u64,
    /// A snapshot (frame) every this many steps.
    pub snapshot_every: u64,
    /// Seed of every random choice.
    pub seed: u64,
    /// Worker threads; 0 = all cores. Results do not depend on it.
    pub threads: u32,
    /// Moisture transport mode.
    pub transport: Transport,
    /// Chemical time acceleration: reactions advance this many seconds per simulated second.
    pub time_acceleration: f64,
    /// When bricks move as rigid bodies (translation and rotation, paper §4.3.3): `false`
    /// never, `true` always, or a number: bricks whose material's Young's modulus is at least
    /// this many Pa (the paper's "rigidity threshold"). Default `false`.
    pub rigid_bricks: RigidBricks,
    /// Fallen pieces drop under gravity as rigid bodies (rapier3d) onto the ground and are
    /// exported as an animation, instead of vanishing (parameters in `[falls]`).
    pub animate_falls: bool,
    /// A checkpoint every this many steps (0 = none).
    pub checkpoint_every: u64,
}

impl Default for SimulationParams {
    fn default() -> Self {
        SimulationParams {
            dt: 1.0,
            steps: 1000,
            snapshot_every: 100,
            seed: 1,
            threads: 0,
            transport: Transport::Particles,
            time_acceleration: 1.0e5,
            rigid_bricks: RigidBricks::Never,
            animate_falls: false,
            checkpoint_every: 500,
        }
    }
}

/// The rigidity threshold of paper §4.3.3: which bricks move as rigid bodies. In TOML
/// `rigid_bricks = false` (never), `true` (always) or a Young's modulus in Pa (bricks whose
/// material's E is at least this are rigid, the others stay stiff springs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RigidBricks {
    Never,
    Always,
    /// Bricks with E ≥ this value, Pa, are rigid.
    AboveModulusPa(f64),
}

impl RigidBricks {
    /// Whether a brick of Young's modulus `e_pa` is rigid.
    pub fn is_rigid(&self, e_pa: f64) -> bool {
        match *self {
            RigidBricks::Never => false,
            RigidBricks::Always => true,
            RigidBricks::AboveModulusPa(t) => e_pa >= t,
        }
    }

    /// Whether any brick can be rigid.
    pub fn enabled(&self) -> bool {
        *self != RigidBricks::Never
    }
}

impl Serialize for RigidBricks {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match *self {
            RigidBricks::Never => s.serialize_bool(false),
            RigidBricks::Always => s.serialize_bool(true),
            RigidBricks::AboveModulusPa(t) => s.serialize_f64(t),
        }
    }
}

impl<'de> Deserialize<'de> for RigidBricks {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = RigidBricks;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a boolean or a Young's modulus threshold in Pa")
            }
            fn visit_bool<E: serde::de::Error>(self, b: bool) -> Result<RigidBricks, E> {
                Ok(if b {
                    RigidBricks::Always
                } else {
                    RigidBricks::Never
                })
            }
            fn visit_f64<E: serde::de::Error>(self, x: f64) -> Result<RigidBricks, E> {
                Ok(RigidBricks::AboveModulusPa(x))
            }
            fn visit_i64<E: serde::de::Error>(self, x: i64) -> Result<RigidBricks, E> {
                Ok(RigidBricks::AboveModulusPa(x as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, x: u64) -> Result<RigidBricks, E> {
                Ok(RigidBricks::AboveModulusPa(x as f64))
            }
        }
        d.deserialize_any(V)
    }
}

/// Animated falls (`simulation.animate_falls`, DESIGN §8): fallen pieces as rigid bodies
/// (rapier3d) under gravity that collide with a ground plane, the wall and each other.
/// Sources of the defaults are in `docs/MODEL.md`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallParams {
    /// Height of the ground plane, patch y, m. Default 0 (the bottom edge of the patch).
    pub ground_y_m: f64,
    /// Coulomb friction coefficient of every contact. Default 0.6.
    pub friction: f64,
    /// Coefficient of restitution of every contact. Default 0.1.
    pub restitution: f64,
    /// Speed at which a piece leaves its socket along the outward normal before it falls
    /// freely, m/s. Default 0.3.
    pub eject_speed_m_s: f64,
    /// Animation (playback) seconds per simulation step: the weathering timeline of the
    /// animation; falls play in real time on it. Default 0.01 (1000 steps = 10 s).
    pub seconds_per_step: f64,
    /// Longest physics time step, s. Default 1/240.
    pub substep_s: f64,
    /// Longest time a piece moves after its release (or a wake-up) before it is held at rest,
    /// s. Default 4.
    pub settle_s: f64,
    /// Keyframes per second of the animation tracks. Default 60.
    pub key_rate_hz: f64,
}

impl Default for FallParams {
    fn default() -> Self {
        FallParams {
            ground_y_m: 0.0,
            friction: 0.6,
            restitution: 0.1,
            eject_speed_m_s: 0.3,
            seconds_per_step: 0.01,
            substep_s: 1.0 / 240.0,
            settle_s: 4.0,
            key_rate_hz: 60.0,
        }
    }
}

impl FallParams {
    /// Checks every range; errors name the key path under `falls.`.
    pub fn validate(&self) -> Result<(), SceneError> {
        let f = self;
        range("falls.ground_y_m", f.ground_y_m, -1e4, 1e4, "m")?;
        range(
            "falls.friction",
            f.friction,
            0.0,
            10.0,
            "Coulomb coefficient",
        )?;
        range("falls.restitution", f.restitution, 0.0, 1.0, "0–1")?;
        range(
            "falls.eject_speed_m_s",
            f.eject_speed_m_s,
            1e-3,
            100.0,
            "m/s",
        )?;
        range(
            "falls.seconds_per_step",
            f.seconds_per_step,
            1e-4,
            100.0,
            "animation s per step",
        )?;
        range("falls.substep_s", f.substep_s, 1e-5, 0.05, "s")?;
        range("falls.settle_s", f.settle_s, 0.01, 1e4, "s")?;
        range("falls.key_rate_hz", f.key_rate_hz, 1.0, 1e4, "1/s")?;
        Ok(())
    }
}

/// The mechanics of paper §4.2–4.3 (DESIGN §6–§8): reactions, springs, breakage and cracks.
/// Every field's unit is in its name or doc; sources are in `docs/MODEL.md`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MechanicsParams {
    /// Saturation s at and above which a voxel counts as saturated: iron corrodes and a
    /// cavity freezes (paper §4.3.2: "only saturated voxels" react), 0–1. Default 0.9.
    pub reaction_saturation: f64,
    /// Corrosion penetration rate of wet iron, µm/year of real time (before
    /// `simulation.time_acceleration`). Default 50 (carbon steel in wet, chloride-bearing
    /// concrete: 1 µA/cm² ≈ 11.6 µm/year, active corrosion 10–100 µm/year, Andrade & Alonso 2001).
    pub corrosion_rate_um_per_year: f64,
    /// Water bound by corrosion, litres per litre of iron corroded. Default 1.27
    /// (2 Fe + 1.5 O₂ + H₂O → 2 FeOOH: 0.5 mol water per mol Fe, molar volumes 18 and 7.09 cm³).
    pub corrosion_water_l_per_l: f64,
    /// Fagerlund's critical saturation S_crit: porous voxels frozen at or above it are frost
    /// damaged, below it freezing does no harm, 0–1. Default 0.9 (Fagerlund 1977).
    pub critical_saturation: f64,
    /// Ice-lens suction: fraction of a wet porous neighbour's water an ice voxel draws per
    /// hour while frozen, 1/h. Default 0.5 (modelling choice; segregation ice grows mm/day).
    pub ice_lens_rate_per_h: f64,
    /// Factor on the stiffness and break strain of springs at frost-damaged voxels, 0–1.
    /// Default 0.5.
    pub frost_damage_factor: f64,
    /// Transmission t of paper Eq. 3 between voxels of one material (and of one brick).
    /// Default 0.99 (paper §4.3.3, brick–brick).
    pub transmission_same: f64,
    /// Transmission t of paper Eq. 3 across an interface between materials (or bricks).
    /// Default 0.1 (paper §4.3.3, brick/plaster).
    pub transmission_interface: f64,
    /// Bond strength of an interface over the weaker side's tensile strength. Default 0.5
    /// (render adhesion and mortar–brick bond 0.1–0.4 MPa, EN 998-1/-2, EN 1052-3).
    pub interface_strength_ratio: f64,
    /// Gravitational acceleration, m/s², acting along −y. Default 9.81.
    pub gravity_m_s2: f64,
    /// Relaxation sweeps (each over the 8 parity colours) per step. Default 16.
    pub iterations: u32,
    /// Force threshold of paper §4.2 as a displacement: a voxel whose relaxation update is
    /// below it is at rest and not updated, m. Default 1e-8.
    pub tolerance_m: f64,
    /// Crack radius r of paper §4.3.4, in voxel edges h. Default 1.5.
    pub crack_radius_h: f64,
}

impl Default for MechanicsParams {
    fn default() -> Self {
        MechanicsParams {
            reaction_saturation: 0.9,
            corrosion_rate_um_per_year: 50.0,
            corrosion_water_l_per_l: 1.27,
            critical_saturation: 0.9,
            ice_lens_rate_per_h: 0.5,
            frost_damage_factor: 0.5,
            transmission_same: 0.99,
            transmission_interface: 0.1,
            interface_strength_ratio: 0.5,
            gravity_m_s2: 9.81,
            iterations: 16,
            tolerance_m: 1.0e-8,
            crack_radius_h: 1.5,
        }
    }
}

impl MechanicsParams {
    /// Checks every range; errors name the key path under `mechanics.`.
    pub fn validate(&self) -> Result<(), SceneError> {
        let m = self;
        range(
            "mechanics.reaction_saturation",
            m.reaction_saturation,
            0.01,
            1.0,
            "saturation, 0–1",
        )?;
        range(
            "mechanics.corrosion_rate_um_per_year",
            m.corrosion_rate_um_per_year,
            0.0,
            1.0e5,
            "µm/year",
        )?;
        range(
            "mechanics.corrosion_water_l_per_l",
            m.corrosion_water_l_per_l,
            0.0,
            10.0,
            "L water per L iron",
        )?;
        range(
            "mechanics.critical_saturation",
            m.critical_saturation,
            0.0,
            1.0,
            "saturation, 0–1",
        )?;
        range(
            "mechanics.ice_lens_rate_per_h",
            m.ice_lens_rate_per_h,
            0.0,
            1.0e6,
            "1/h",
        )?;
        range(
            "mechanics.frost_damage_factor",
            m.frost_damage_factor,
            0.01,
            1.0,
            "factor, 0.01–1",
        )?;
        range(
            "mechanics.transmission_same",
            m.transmission_same,
            1e-3,
            1.0,
            "factor of paper Eq. 3",
        )?;
        range(
            "mechanics.transmission_interface",
            m.transmission_interface,
            1e-3,
            1.0,
            "factor of paper Eq. 3",
        )?;
        range(
            "mechanics.interface_strength_ratio",
            m.interface_strength_ratio,
            1e-3,
            10.0,
            "factor",
        )?;
        range("mechanics.gravity_m_s2", m.gravity_m_s2, 0.0, 100.0, "m/s²")?;
        int_range("mechanics.iterations", m.iterations as u64, 1, 10_000)?;
        range("mechanics.tolerance_m", m.tolerance_m, 1e-15, 1.0, "m")?;
        range(
            "mechanics.crack_radius_h",
            m.crack_radius_h,
            0.5,
            10.0,
            "voxel edges",
        )?;
        Ok(())
    }
}

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scene {
    /// Free text shown by `deepweather presets` and `info`.
    pub description: String,
    pub patch: PatchParams,
    pub layers: Vec<LayerParams>,
    pub masonry: MasonryParams,
    pub inserts: Vec<InsertParams>,
    pub boundary: BoundaryParams,
    pub climate: ClimateParams,
    pub rain: RainParams,
    pub simulation: SimulationParams,
    /// Reactions, springs, breakage and cracks.
    pub mechanics: MechanicsParams,
    /// Animated falls (with `simulation.animate_falls`).
    pub falls: FallParams,
    /// Overrides of material parameters, by material name.
    pub materials: BTreeMap<String, MaterialParamsOverride>,
}

/// Optional overrides of one material's parameters (fields as in [`MaterialParams`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaterialParamsOverride {
    pub density_kg_m3: Option<f64>,
    pub porosity: Option<f64>,
    pub theta_s: Option<f64>,
    pub theta_i: Option<f64>,
    pub sorptivity_mm_min05: Option<f64>,
    pub diffusivity_exponent_b: Option<f64>,
    pub young_modulus_pa: Option<f64>,
    pub tensile_strength_pa: Option<f64>,
    pub expansion_ratio: Option<f64>,
    pub drying_rate_per_h: Option<f64>,
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            description: String::new(),
            patch: PatchParams::default(),
            layers: vec![LayerParams {
                material: "lime_plaster".into(),
                thickness: 0.1,
            }],
            masonry: MasonryParams::default(),
            inserts: Vec::new(),
            boundary: BoundaryParams::default(),
            climate: ClimateParams::default(),
            rain: RainParams::default(),
            simulation: SimulationParams::default(),
            mechanics: MechanicsParams::default(),
            falls: FallParams::default(),
            materials: BTreeMap::new(),
        }
    }
}

/// Largest lattice a scene may ask for, cells (u32 cell indices; memory is checked separately).
pub const MAX_CELLS: u64 = 4_000_000_000;

/// Bytes the state needs per lattice cell and per voxel (see `docs/PERFORMANCE.md`).
pub const BYTES_PER_CELL: u64 = 4;
/// Bytes of per-voxel state (struct of arrays, springs as an 18-bit mask).
pub const BYTES_PER_VOXEL: u64 = crate::voxel::BYTES_PER_VOXEL as u64;
/// Bytes per voxel the stages work in beyond the state and the solver's kept block copies:
/// the water stage's walks and flights, the lists of moved voxels and broken springs, the
/// crack points, the components' labels, the threads' buffers. Measured in the `deepweather
/// bench` scenario (rust, cracks, falls): 46 B on large-wall, 69 B on standard-wall after 40
/// steps and still growing slowly with the damage (test `memory.rs`); 100 B leaves room for
/// a long run.
pub const WORKING_BYTES_PER_VOXEL: u64 = 100;

impl Scene {
    /// Parses TOML text, applies `overrides` (dotted key path, TOML value text) and validates.
    pub fn from_toml_str(text: &str, overrides: &[(String, String)]) -> Result<Scene, SceneError> {
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
            let at = match e.span() {
                Some(span) => {
                    let before = &text[..span.start.min(text.len())];
                    let line = before.matches('\n').count() + 1;
                    let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                    format!("line {line}, column {col}: ")
                }
                None => String::new(),
            };
            SceneError::new(
                "(toml)",
                format!("syntax error at {at}{}", one_line(e.message())),
            )
        })?;
        for (key, value) in overrides {
            apply_override(&mut table, key, value)?;
        }
        Scene::from_table(table)
    }

    /// Parses raw bytes (which must be UTF-8), as read from a file.
    pub fn from_toml_bytes(
        bytes: &[u8],
        overrides: &[(String, String)],
    ) -> Result<Scene, SceneError> {
        let text = std::str::from_utf8(bytes).map_err(|e| {
            SceneError::new(
                "(file)",
                format!(
                    "not UTF-8 text (invalid byte at offset {})",
                    e.valid_up_to()
                ),
            )
        })?;
        Scene::from_toml_str(text, overrides)
    }

    /// Builds a scene from an already parsed TOML table and validates it.
    pub fn from_table(table: toml::Table) -> Result<Scene, SceneError> {
        check_depth(&toml::Value::Table(table.clone()), 0, "")?;
        let value = toml::Value::Table(table);
        let scene: Scene = serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            let path = if path == "." {
                "(scene)".to_string()
            } else {
                path
            };
            let msg = one_line(&e.inner().to_string());
            // The toml deserializer appends " in `path`"; the path is already in front.
            let msg = match msg.rfind(" in `") {
                Some(i) if msg.ends_with('`') => msg[..i].to_string(),
                _ => msg,
            };
            SceneError::new(path, msg)
        })?;
        scene.validate()?;
        Ok(scene)
    }

    /// The scene as TOML text (fully resolved: every default written out).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a validated scene always serialises")
    }

    /// Lattice dimensions (nx, ny, nz of the wall, margin cells in front).
    pub fn lattice_dims(&self) -> (usize, usize, usize, usize) {
        let h = self.patch.h;
        let n = |l: f64| ((l / h).round() as usize).max(1);
        (
            n(self.patch.size[0]),
            n(self.patch.size[1]),
            n(self.patch.size[2]),
            (self.patch.air_margin / h).ceil() as usize,
        )
    }

    /// The material table of this scene: defaults with `[materials.*]` overrides applied.
    pub fn material_table(&self) -> MaterialTable {
        let mut table = MaterialTable::default();
        for (name, o) in &self.materials {
            let m = MaterialId::from_name(name).expect("validated");
            let p: &mut MaterialParams = table.get_mut(m);
            macro_rules! set {
                ($($f:ident),*) => { $( if let Some(v) = o.$f { p.$f = v; } )* };
            }
            set!(
                density_kg_m3,
                porosity,
                theta_s,
                theta_i,
                sorptivity_mm_min05,
                diffusivity_exponent_b,
                young_modulus_pa,
                tensile_strength_pa,
                expansion_ratio,
                drying_rate_per_h
            );
        }
        table
    }

    /// Estimated memory of the simulation, bytes: the state (lattice cells, and voxels with a
    /// margin of a tenth for growth products; every cell of the wall is a voxel), the stages'
    /// working memory per voxel ([`WORKING_BYTES_PER_VOXEL`]) and the solver's kept block
    /// copies at their most ([`crate::springs::kept_copies_bytes`]). Snapshot outputs come on
    /// top (`docs/PERFORMANCE.md`, "Memory of a run").
    pub fn memory_estimate_bytes(&self) -> u64 {
        let (nx, ny, nz, m) = self.lattice_dims();
        let cells = (nx * ny * (nz + m)) as u64;
        let voxels = (nx * ny * nz) as u64;
        let b = crate::blocks::BLOCK;
        let blocks = nx.div_ceil(b) * ny.div_ceil(b) * (nz + m).div_ceil(b);
        cells * BYTES_PER_CELL
            + voxels * (BYTES_PER_VOXEL * 11 / 10 + WORKING_BYTES_PER_VOXEL)
            + crate::springs::kept_copies_bytes(blocks) as u64
    }

    /// About the smallest voxel size `patch.h` (m) at which [`Scene::memory_estimate_bytes`]
    /// fits in `bytes`: memory goes about as 1/h³, but the kept copies' part is capped, so the
    /// guess from the cube root is grown by 2 % steps until it fits (within 2 % of the
    /// smallest). `None` if no voxel up to half a metre fits.
    pub fn smallest_h_within(&self, bytes: u64) -> Option<f64> {
        let need = self.memory_estimate_bytes();
        let mut s = self.clone();
        s.patch.h = self.patch.h * (need as f64 / bytes.max(1) as f64).cbrt().max(1.0);
        while s.memory_estimate_bytes() > bytes {
            s.patch.h *= 1.02;
            if s.patch.h > 0.5 {
                return None;
            }
        }
        Some(s.patch.h)
    }

    /// Checks every range and the geometry.
    pub fn validate(&self) -> Result<(), SceneError> {
        let p = &self.patch;
        for (i, axis) in ["width", "height", "thickness"].iter().enumerate() {
            range(
                &format!("patch.size[{i}]"),
                p.size[i],
                1e-3,
                100.0,
                &format!("the patch {axis} in m"),
            )?;
        }
        range("patch.h", p.h, 1e-4, 0.5, "the voxel size in m")?;
        range("patch.air_margin", p.air_margin, 0.0, 10.0, "m")?;
        for i in 0..3 {
            range(
                &format!("patch.size[{i}]"),
                p.size[i],
                p.h,
                100.0,
                "at least one voxel (patch.h) in m",
            )?;
            finite(&format!("patch.origin[{i}]"), p.origin[i])?;
            finite(&format!("patch.normal[{i}]"), p.normal[i])?;
            finite(&format!("patch.up[{i}]"), p.up[i])?;
        }
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if norm(p.normal) < 1e-9 {
            return Err(SceneError::new("patch.normal", "must be a non-zero vector"));
        }
        if norm(p.up) < 1e-9 {
            return Err(SceneError::new("patch.up", "must be a non-zero vector"));
        }
        let dot = p.normal.iter().zip(p.up).map(|(a, b)| a * b).sum::<f64>()
            / (norm(p.normal) * norm(p.up));
        if dot.abs() > 1e-3 {
            return Err(SceneError::new(
                "patch.up",
                format!(
                    "{:?} must be perpendicular to patch.normal {:?} (cosine {dot:.3})",
                    p.up, p.normal
                ),
            ));
        }
        let (nx, ny, nz, m) = self.lattice_dims();
        let cells = nx as u64 * ny as u64 * (nz + m) as u64;
        if cells > MAX_CELLS {
            return Err(SceneError::new(
                "patch",
                format!("{nx}×{ny}×{} = {cells} lattice cells is more than the {MAX_CELLS} allowed; raise patch.h or shrink patch.size", nz + m),
            ));
        }

        if self.layers.is_empty() {
            return Err(SceneError::new(
                "layers",
                "at least one [[layers]] entry is required",
            ));
        }
        let mut total = 0.0;
        for (i, layer) in self.layers.iter().enumerate() {
            let path = format!("layers[{i}]");
            if layer.material != "masonry" {
                material(&format!("{path}.material"), &layer.material, "or `masonry`")?;
            }
            range(
                &format!("{path}.thickness"),
                layer.thickness,
                1e-9,
                100.0,
                "m, more than 0",
            )?;
            if layer.thickness < p.h * 0.5 {
                return Err(SceneError::new(
                    format!("{path}.thickness"),
                    format!(
                        "{} m is thinner than half a voxel (patch.h = {} m); it would vanish",
                        layer.thickness, p.h
                    ),
                ));
            }
            total += layer.thickness;
        }
        if total > p.size[2] * (1.0 + 1e-9) + 1e-12 {
            return Err(SceneError::new(
                "layers",
                format!(
                    "the layers add up to {total} m, thicker than the wall (patch.size[2] = {} m)",
                    p.size[2]
                ),
            ));
        }

        let mas = &self.masonry;
        range(
            "masonry.brick_length",
            mas.brick_length,
            p.h,
            10.0,
            "m, at least one voxel",
        )?;
        range(
            "masonry.brick_height",
            mas.brick_height,
            p.h,
            10.0,
            "m, at least one voxel",
        )?;
        range(
            "masonry.brick_width",
            mas.brick_width,
            p.h,
            10.0,
            "m, at least one voxel",
        )?;
        range("masonry.joint", mas.joint, 0.0, 1.0, "m")?;
        range("masonry.y_min", mas.y_min, 0.0, 1e9, "m")?;
        range(
            "masonry.y_max",
            mas.y_max,
            mas.y_min,
            1e9,
            "m, at least masonry.y_min",
        )?;
        material("masonry.brick_material", &mas.brick_material, "")?;
        material("masonry.mortar_material", &mas.mortar_material, "")?;
        material("masonry.fill_material", &mas.fill_material, "")?;

        for (i, ins) in self.inserts.iter().enumerate() {
            self.validate_insert(i, ins)?;
        }

        let c = &self.climate;
        if c.phases.is_empty() {
            return Err(SceneError::new(
                "climate.phases",
                "at least one phase is required",
            ));
        }
        for (i, ph) in c.phases.iter().enumerate() {
            let path = format!("climate.phases[{i}]");
            range(
                &format!("{path}.duration_h"),
                ph.duration_h,
                1e-6,
                1e7,
                "h, more than 0",
            )?;
            range(
                &format!("{path}.rain_mm_h"),
                ph.rain_mm_h,
                0.0,
                500.0,
                "mm/h",
            )?;
            range(
                &format!("{path}.wind_speed_m_s"),
                ph.wind_speed_m_s,
                0.0,
                100.0,
                "m/s",
            )?;
            range(
                &format!("{path}.wind_angle_deg"),
                ph.wind_angle_deg,
                -90.0,
                90.0,
                "degrees from the wall normal",
            )?;
            range(
                &format!("{path}.temperature_c"),
                ph.temperature_c,
                -60.0,
                60.0,
                "°C",
            )?;
            for k in 0..3 {
                finite(&format!("{path}.rain_direction[{k}]"), ph.rain_direction[k])?;
            }
            if ph.wind_speed_m_s == 0.0 && ph.rain_mm_h > 0.0 && ph.rain_direction[2] <= 0.0 {
                return Err(SceneError::new(
                    format!("{path}.rain_direction"),
                    format!(
                        "{:?} must point into the wall (z component > 0) for rain to reach it",
                        ph.rain_direction
                    ),
                ));
            }
        }

        let r = &self.rain;
        range(
            "rain.particles_per_s",
            r.particles_per_s,
            0.0,
            1e7,
            "particles per simulated second",
        )?;
        range("rain.speed_m_s", r.speed_m_s, 0.01, 100.0, "m/s")?;
        for k in 0..4 {
            range(&format!("rain.rect[{k}]"), r.rect[k], -1e9, 1e9, "m")?;
        }
        if r.rect[2] <= r.rect[0] || r.rect[3] <= r.rect[1] {
            return Err(SceneError::new(
                "rain.rect",
                format!(
                    "{:?} must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0",
                    r.rect
                ),
            ));
        }
        if r.shape == RainShape::Mask && r.mask.is_empty() {
            return Err(SceneError::new(
                "rain.mask",
                "shape = \"mask\" needs a PNG file path in rain.mask",
            ));
        }

        let s = &self.simulation;
        range("simulation.dt", s.dt, 1e-6, 86400.0, "s")?;
        int_range("simulation.steps", s.steps, 0, 100_000_000)?;
        int_range(
            "simulation.snapshot_every",
            s.snapshot_every,
            1,
            100_000_000,
        )?;
        int_range("simulation.threads", s.threads as u64, 0, 1024)?;
        int_range(
            "simulation.checkpoint_every",
            s.checkpoint_every,
            0,
            100_000_000,
        )?;
        range(
            "simulation.time_acceleration",
            s.time_acceleration,
            1.0,
            1e12,
            "(dimensionless, ≥ 1)",
        )?;
        if let RigidBricks::AboveModulusPa(t) = s.rigid_bricks {
            range(
                "simulation.rigid_bricks",
                t,
                0.0,
                1e13,
                "true, false or the Young's modulus in Pa above which bricks are rigid",
            )?;
        }
        self.mechanics.validate()?;
        self.falls.validate()?;

        for (name, o) in &self.materials {
            let path = format!("materials.{name}");
            if MaterialId::from_name(name).is_none() {
                return Err(SceneError::new(
                    &path,
                    format!(
                        "unknown material `{name}`; known: {}",
                        MaterialId::names_list()
                    ),
                ));
            }
            let chk =
                |f: &str, v: Option<f64>, lo: f64, hi: f64, unit: &str| -> Result<(), SceneError> {
                    match v {
                        Some(v) => range(&format!("{path}.{f}"), v, lo, hi, unit),
                        None => Ok(()),
                    }
                };
            chk("density_kg_m3", o.density_kg_m3, 0.1, 30000.0, "kg/m³")?;
            chk("porosity", o.porosity, 0.0, 1.0, "(volume fraction)")?;
            chk("theta_s", o.theta_s, 0.0, 1.0, "(volume fraction)")?;
            chk("theta_i", o.theta_i, 0.0, 1.0, "(volume fraction)")?;
            chk(
                "sorptivity_mm_min05",
                o.sorptivity_mm_min05,
                0.0,
                100.0,
                "mm/min^½",
            )?;
            chk(
                "diffusivity_exponent_b",
                o.diffusivity_exponent_b,
                0.0,
                20.0,
                "(dimensionless)",
            )?;
            chk("young_modulus_pa", o.young_modulus_pa, 1e3, 1e13, "Pa")?;
            chk(
                "tensile_strength_pa",
                o.tensile_strength_pa,
                1.0,
                1e10,
                "Pa",
            )?;
            chk(
                "expansion_ratio",
                o.expansion_ratio,
                1.0,
                20.0,
                "(product volume per reactant volume)",
            )?;
            chk("drying_rate_per_h", o.drying_rate_per_h, 0.0, 100.0, "1/h")?;
        }
        let table = self.material_table();
        for m in MaterialId::ALL {
            let mp = table.get(m);
            if mp.theta_i > mp.theta_s {
                return Err(SceneError::new(
                    format!("materials.{}.theta_i", m.name()),
                    format!("{} is more than theta_s = {}; the initial water content cannot exceed capacity", mp.theta_i, mp.theta_s),
                ));
            }
        }
        Ok(())
    }

    fn validate_insert(&self, i: usize, ins: &InsertParams) -> Result<(), SceneError> {
        let path = format!("inserts[{i}]");
        let [w, hgt, t] = self.patch.size;
        match ins {
            InsertParams::Pipe {
                material: mat,
                axis,
                outer_diameter,
                wall_thickness,
                position,
                count,
                depth_range,
            } => {
                material(&format!("{path}.material"), mat, "")?;
                if !matches!(mat.as_str(), "iron" | "lead") {
                    return Err(SceneError::new(
                        format!("{path}.material"),
                        format!("`{mat}`: a pipe is `iron` or `lead`"),
                    ));
                }
                range(
                    &format!("{path}.outer_diameter"),
                    *outer_diameter,
                    self.patch.h,
                    t,
                    "m, at least one voxel and at most the wall thickness",
                )?;
                range(
                    &format!("{path}.wall_thickness"),
                    *wall_thickness,
                    self.patch.h * 0.5,
                    outer_diameter * 0.5,
                    "m, at most half the outer diameter",
                )?;
                let across = match axis {
                    Axis::X => hgt,
                    Axis::Y => w,
                };
                let r = outer_diameter * 0.5;
                match (position, count) {
                    (Some(_), Some(_)) => {
                        return Err(SceneError::new(
                            &path,
                            "give either `position` or `count`, not both",
                        ));
                    }
                    (None, None) => {
                        return Err(SceneError::new(
                            &path,
                            "a pipe needs `position = [a, z]` or `count = N`",
                        ));
                    }
                    (Some([a, z]), None) => {
                        range(
                            &format!("{path}.position[0]"),
                            *a,
                            r,
                            across - r,
                            "m: the pipe must lie inside the patch",
                        )?;
                        range(
                            &format!("{path}.position[1]"),
                            *z,
                            r,
                            t - r,
                            "m: the pipe must lie inside the wall thickness",
                        )?;
                    }
                    (None, Some(n)) => {
                        int_range(&format!("{path}.count"), *n as u64, 1, 1000)?;
                        if across < 2.0 * r || t < 2.0 * r {
                            return Err(SceneError::new(
                                format!("{path}.outer_diameter"),
                                format!("{outer_diameter} m pipes do not fit in the patch"),
                            ));
                        }
                    }
                }
                if let Some([z0, z1]) = depth_range {
                    range(
                        &format!("{path}.depth_range[0]"),
                        *z0,
                        r,
                        t - r,
                        "m: centre depths where the pipe fits",
                    )?;
                    range(
                        &format!("{path}.depth_range[1]"),
                        *z1,
                        *z0,
                        t - r,
                        "m: at least depth_range[0], where the pipe fits",
                    )?;
                }
            }
            InsertParams::Rebar {
                material: mat,
                diameter,
                spacing,
                cover,
            } => {
                material(&format!("{path}.material"), mat, "")?;
                range(
                    &format!("{path}.diameter"),
                    *diameter,
                    self.patch.h * 0.5,
                    t,
                    "m",
                )?;
                range(
                    &format!("{path}.spacing"),
                    *spacing,
                    *diameter,
                    100.0,
                    "m, at least the bar diameter",
                )?;
                range(
                    &format!("{path}.cover"),
                    *cover,
                    0.0,
                    t - 2.0 * diameter,
                    "m: both bar layers must lie inside the wall",
                )?;
            }
            InsertParams::Cavity { min, max } => {
                for k in 0..3 {
                    let lim = self.patch.size[k];
                    range(
                        &format!("{path}.min[{k}]"),
                        min[k],
                        0.0,
                        lim,
                        "m, inside the patch",
                    )?;
                    range(
                        &format!("{path}.max[{k}]"),
                        max[k],
                        min[k],
                        lim,
                        "m, inside the patch and above min",
                    )?;
                }
            }
        }
        Ok(())
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn finite(path: &str, v: f64) -> Result<(), SceneError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(SceneError::new(path, format!("{v} is not a finite number")))
    }
}

/// A number as people write it: up to 6 significant digits, exponent form when tiny or huge.
pub fn num(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    if v.abs() < 1e-4 || v.abs() >= 1e9 {
        return format!("{v:e}");
    }
    let digits = (5 - v.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn range(path: &str, v: f64, lo: f64, hi: f64, what: &str) -> Result<(), SceneError> {
    finite(path, v)?;
    if v < lo || v > hi {
        return Err(SceneError::new(
            path,
            format!(
                "{} is out of range: allowed {} to {} ({what})",
                num(v),
                num(lo),
                num(hi)
            ),
        ));
    }
    Ok(())
}

fn int_range(path: &str, v: u64, lo: u64, hi: u64) -> Result<(), SceneError> {
    if v < lo || v > hi {
        return Err(SceneError::new(
            path,
            format!("{v} is out of range: allowed {lo} to {hi}"),
        ));
    }
    Ok(())
}

fn material(path: &str, name: &str, extra: &str) -> Result<(), SceneError> {
    if MaterialId::from_name(name).is_none() {
        return Err(SceneError::new(
            path,
            format!(
                "unknown material `{name}`; known: {}{}{}",
                MaterialId::names_list(),
                if extra.is_empty() { "" } else { " " },
                extra
            ),
        ));
    }
    Ok(())
}

const MAX_DEPTH: usize = 8;

fn check_depth(v: &toml::Value, depth: usize, path: &str) -> Result<(), SceneError> {
    if depth > MAX_DEPTH {
        return Err(SceneError::new(
            path,
            format!("nested more than {MAX_DEPTH} levels deep; scenes are at most 4"),
        ));
    }
    match v {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                check_depth(v, depth + 1, &p)?;
            }
        }
        toml::Value::Array(a) => {
            for (i, v) in a.iter().enumerate() {
                check_depth(v, depth + 1, &format!("{path}[{i}]"))?;
            }
        }
        _ => {}
    }
    Ok(())
}

/// Applies one `--set KEY=VALUE` override. KEY is a dotted path (`simulation.dt`,
/// `layers.0.thickness`); VALUE is TOML (`0.5`, `"brick"`, `[1, 2]`), or a bare word taken
/// as a string.
pub fn apply_override(table: &mut toml::Table, key: &str, value: &str) -> Result<(), SceneError> {
    let path = format!("--set {key}");
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").expect("parsed key"),
        Err(_) => {
            if value.is_empty() || value.contains(['"', '[', ']', '{', '}', '=', '\n']) {
                return Err(SceneError::new(
                    path,
                    format!("`{value}` is not a TOML value"),
                ));
            }
            toml::Value::String(value.to_string())
        }
    };
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(SceneError::new(
            path,
            "the key must be a dotted path such as simulation.dt",
        ));
    }
    let mut root = toml::Value::Table(std::mem::take(table));
    let result = set_path(&mut root, &parts, 0, parsed, &path);
    if let toml::Value::Table(t) = root {
        *table = t;
    }
    result
}

fn set_path(
    cur: &mut toml::Value,
    parts: &[&str],
    i: usize,
    value: toml::Value,
    path: &str,
) -> Result<(), SceneError> {
    let part = parts[i];
    let last = i + 1 == parts.len();
    let here = || parts[..i].join(".");
    let next: &mut toml::Value = match cur {
        toml::Value::Table(t) => {
            if last {
                t.insert(part.to_string(), value);
                return Ok(());
            }
            t.entry(part.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        }
        toml::Value::Array(a) => {
            let idx: usize = part.parse().map_err(|_| {
                SceneError::new(
                    path,
                    format!("`{part}` must be an index into the list at `{}`", here()),
                )
            })?;
            let len = a.len();
            let slot = a.get_mut(idx).ok_or_else(|| {
                SceneError::new(
                    path,
                    format!(
                        "index {idx} is past the end of `{}` ({len} entries)",
                        here()
                    ),
                )
            })?;
            if last {
                *slot = value;
                return Ok(());
            }
            slot
        }
        _ => {
            return Err(SceneError::new(
                path,
                format!("`{}` is not a table", here()),
            ))
        }
    };
    set_path(next, parts, i + 1, value, path)
}
