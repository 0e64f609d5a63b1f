//! Animated falls (DESIGN §8, `simulation.animate_falls`, issue #5): fallen pieces do not
//! vanish, they fall as rigid bodies under gravity, collide with a ground plane, the wall and
//! each other, and come to rest. The rigid-body engine is rapier3d (Dimforge), run
//! single-threaded (no `parallel` feature), so it is deterministic.
//!
//! The fall dynamics never feeds back into the weathering (a fallen piece has left the wall),
//! so it is a pure function of the run's fall record: which pieces fell in which step
//! ([`crate::falling::FallenPiece`], with the number of voxels the run had then) and the wall
//! as it was at that step, which the final state still knows (a voxel was in the wall at step k
//! when it existed then and fell after k, or not at all). A [`FallWorld`] replays that record
//! step by step on the animation timeline — world time = steps × `falls.seconds_per_step`, so
//! weathering plays compressed and falls in real time — and can be advanced incrementally
//! during a run or rebuilt from scratch after a checkpoint: both give the same result, bit for
//! bit. It lives beside the state as a cache ([`FallCache`]) and is never checkpointed.
//!
//! Per weathering step k the world (1) runs `n = ceil(seconds_per_step / substep_s)` physics
//! substeps, then (2) takes the pieces that fell in step k: the wall collider is rebuilt from
//! the wall of that step (a voxel skin four cells deep behind the front-most voxel of every
//! column: all a piece in front of the wall can touch) and each piece becomes a body at its
//! place, with its voxels' mass (ρ·h³ each, centre of mass, inertia tensor of the cubes) and the
//! convex hull of its voxels as collider. A piece first leaves its socket along the outward
//! normal (−z) at `eject_speed_m_s`, as a kinematic body that touches nothing, through the
//! cells the falling stage found clear, until it is in front of the wall along its way down; then it is released as a
//! dynamic body (keeping that outward speed) and falls freely. `space` voxels (cavity air) have
//! no mass or shape; a piece of nothing else vanishes. Sleeping bodies are at rest; a piece
//! still moving `settle_s` after its release is put to rest. Keys (time, position of the
//! centre of mass, rotation) are recorded at `key_rate_hz` while a piece moves.

use rapier3d::prelude::*;

use crate::lattice::Lattice;
use crate::material::{MaterialId, MaterialTable, MATERIAL_COUNT};
use crate::scene::FallParams;
use crate::sim::Simulation;
use crate::state::State;

/// Voxels of the wall skin behind the front-most voxel of each column.
const SKIN_CELLS: usize = 4;
/// Rapier's length unit (typical object size), m: sets its contact tolerances (0.1 mm allowed
/// penetration).
const LENGTH_UNIT_M: f32 = 0.1;
/// A body at rest: slower than 2 cm/s (in length units) and 0.3 rad/s for 0.3 s.
const SLEEP_LINEAR: f32 = 0.2;
const SLEEP_ANGULAR_RAD_S: f32 = 0.3;
const SLEEP_AFTER_S: f32 = 0.3;

/// The motion of one fallen piece on the animation timeline (patch axes, seconds).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FallTrack {
    /// Index of the fallen piece ([`crate::falling::FallenPiece::id`]).
    pub piece: u32,
    /// When the piece fell (end of its fall step), animation s.
    pub start_s: f64,
    /// When it left its socket and began to fall freely.
    pub release_s: Option<f64>,
    /// Height of its lowest point above the ground at release, m.
    pub release_height_m: f64,
    /// First contact with the ground or with a piece that has landed (the end of its free fall).
    pub landed_s: Option<f64>,
    /// When it last came to rest.
    pub rest_s: Option<f64>,
    /// Its centre of mass where it fell from (the body origin; rotations are about it), m.
    pub com: [f32; 3],
    /// Mass, kg.
    pub mass_kg: f64,
    /// Key times, animation s (the first is `start_s`).
    pub times: Vec<f32>,
    /// Centre of mass at each key, m.
    pub translations: Vec<[f32; 3]>,
    /// Rotation since the fall at each key, unit quaternion (x, y, z, w).
    pub rotations: Vec<[f32; 4]>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// Leaving the socket: kinematic until the centre of mass has moved this far out (z), m.
    Ejecting(f32),
    Falling,
}

struct Body {
    /// Its track in `FallWorld::tracks`.
    track: usize,
    handle: RigidBodyHandle,
    collider: ColliderHandle,
    phase: Phase,
    sleeping: bool,
    last_key: f64,
    /// Time of release or of the last wake-up, s.
    moving_since: f64,
}

/// The rapier world of a run's falls (see the module doc).
pub struct FallWorld {
    world: PhysicsWorld,
    /// Weathering steps replayed so far.
    pub steps: u64,
    /// World time, animation s.
    pub time_s: f64,
    /// Fallen pieces taken so far.
    pub next_piece: usize,
    bodies: Vec<Body>,
    /// One track per fallen piece taken, in order.
    pub tracks: Vec<FallTrack>,
    ground: ColliderHandle,
    wall: Option<ColliderHandle>,
    wall_body: RigidBodyHandle,
    /// Fall step per voxel (u64::MAX: never or not yet known), and how many fallen pieces it has
    /// seen.
    fall_step: Vec<u64>,
    fall_step_pieces: usize,
    /// Front-most wall cell (kz) per column after the last fall step (u32::MAX: none).
    front: Vec<u32>,
    /// Mass of a voxel of each material, kg.
    voxel_mass: [f64; MATERIAL_COUNT],
    params: FallParams,
    /// Whether [`FallWorld::finish`] ran (the world is then past the run's last step).
    pub finished: bool,
}

impl std::fmt::Debug for FallWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FallWorld")
            .field("steps", &self.steps)
            .field("time_s", &self.time_s)
            .field("pieces", &self.tracks.len())
            .finish()
    }
}

/// The fall world kept beside the state (never checkpointed; cloning drops it, it is rebuilt
/// from the fall record on demand).
#[derive(Default, Debug)]
pub struct FallCache(pub Option<Box<FallWorld>>);

impl Clone for FallCache {
    fn clone(&self) -> Self {
        FallCache(None)
    }
}

impl FallWorld {
    /// An empty world for a patch: the ground plane and the wall around the patch.
    pub fn new(
        params: &FallParams,
        lattice: &Lattice,
        materials: &MaterialTable,
        gravity_m_s2: f64,
    ) -> FallWorld {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, -gravity_m_s2 as f32, 0.0);
        world.integration_parameters.length_unit = LENGTH_UNIT_M;
        let ground = world.colliders.insert(
            ColliderBuilder::new(SharedShape::halfspace(Vector::Y))
                .translation(Vector::new(0.0, params.ground_y_m as f32, 0.0))
                .friction(params.friction as f32)
                .restitution(params.restitution as f32),
        );
        // The wall goes on beyond the patch (left, right, below down to the ground): boxes
        // behind the exterior face plane, so pieces never pass into it there.
        let wall_body = world.bodies.insert(RigidBodyBuilder::fixed());
        let (w, hgt, t) = (
            (lattice.nx as f64 * lattice.h) as f32,
            (lattice.ny as f64 * lattice.h) as f32,
            (lattice.nz as f64 * lattice.h) as f32,
        );
        let g = params.ground_y_m as f32;
        let (bottom, top) = (g.min(0.0) - 1.0, hgt + 1.0);
        let side = 1.0f32;
        let mut boxes = vec![
            // left and right of the patch
            (
                Vector::new(-side * 0.5, (bottom + top) * 0.5, t * 0.5),
                Vector::new(side * 0.5, (top - bottom) * 0.5, t * 0.5),
            ),
            (
                Vector::new(w + side * 0.5, (bottom + top) * 0.5, t * 0.5),
                Vector::new(side * 0.5, (top - bottom) * 0.5, t * 0.5),
            ),
        ];
        if g < 0.0 {
            boxes.push((
                Vector::new(w * 0.5, (bottom + 0.0) * 0.5, t * 0.5),
                Vector::new(w * 0.5, -bottom * 0.5, t * 0.5),
            ));
        }
        for (c, half) in boxes {
            world.colliders.insert_with_parent(
                ColliderBuilder::cuboid(half.x, half.y, half.z)
                    .translation(c)
                    .friction(params.friction as f32)
                    .restitution(params.restitution as f32),
                wall_body,
                &mut world.bodies,
            );
        }
        FallWorld {
            world,
            steps: 0,
            time_s: 0.0,
            next_piece: 0,
            bodies: Vec::new(),
            tracks: Vec::new(),
            ground,
            wall: None,
            wall_body,
            fall_step: Vec::new(),
            fall_step_pieces: 0,
            front: Vec::new(),
            voxel_mass: std::array::from_fn(|m| {
                materials.by_code(m as u8).density_kg_m3 * lattice.h.powi(3)
            }),
            params: params.clone(),
            finished: false,
        }
    }

    /// Substeps per weathering step and their length, s.
    fn substeps(&self) -> (usize, f64) {
        let p = &self.params;
        let n = (p.seconds_per_step / p.substep_s).ceil().max(1.0) as usize;
        (n, p.seconds_per_step / n as f64)
    }

    /// Whether any body still moves.
    pub fn moving(&self) -> bool {
        self.bodies.iter().any(|b| !b.sleeping)
    }

    /// Replays weathering step `k` of the run whose state is `state` (see the module doc).
    pub fn replay_step(&mut self, state: &State, k: u64) {
        if self.moving() {
            let (n, dt) = self.substeps();
            for _ in 0..n {
                self.substep(dt);
            }
        } else {
            self.time_s += self.params.seconds_per_step;
        }
        self.steps = k + 1;
        self.time_s = self.steps as f64 * self.params.seconds_per_step;
        let fallen = &state.pieces.fallen;
        if self.next_piece < fallen.len() && fallen[self.next_piece].step == k {
            self.update_fall_steps(state);
            self.rebuild_wall(state, k);
            while self.next_piece < fallen.len() && fallen[self.next_piece].step == k {
                self.insert_piece(state, self.next_piece);
                self.next_piece += 1;
            }
        }
    }

    /// Runs substeps until every body rests (at most `settle_s` more).
    pub fn finish(&mut self) {
        self.finished = true;
        let (_, dt) = self.substeps();
        // Each wake-up restarts a piece's `settle_s`; chains of wake-ups end here at the latest,
        // and whatever still moves is then held where it is.
        let end = self.time_s + 10.0 * self.params.settle_s + self.params.seconds_per_step;
        while self.moving() && self.time_s < end {
            self.substep(dt);
        }
        let t = self.time_s;
        for b in self.bodies.iter_mut().filter(|b| !b.sleeping) {
            let rb = &mut self.world.bodies[b.handle];
            rb.sleep();
            let track = &mut self.tracks[b.track];
            push_key(track, t, rb);
            track.rest_s = Some(t);
            b.sleeping = true;
        }
    }

    fn substep(&mut self, dt: f64) {
        self.world.integration_parameters.dt = dt as f32;
        self.world.step();
        self.time_s += dt;
        let t = self.time_s;
        let key_dt = 1.0 / self.params.key_rate_hz;
        let settle = self.params.settle_s;
        let mut grounded: std::collections::HashSet<ColliderHandle> = self
            .bodies
            .iter()
            .filter(|b| self.tracks[b.track].landed_s.is_some())
            .map(|b| b.collider)
            .collect();
        grounded.insert(self.ground);
        for b in self.bodies.iter_mut() {
            let track = &mut self.tracks[b.track];
            let rb = &mut self.world.bodies[b.handle];
            if let Phase::Ejecting(z_end) = b.phase {
                if rb.translation().z <= z_end {
                    let v = rb.linvel();
                    rb.set_body_type(RigidBodyType::Dynamic, true);
                    rb.set_linvel(v, true);
                    b.phase = Phase::Falling;
                    b.moving_since = t;
                    track.release_s = Some(t);
                    let c = &mut self.world.colliders[b.collider];
                    c.set_collision_groups(InteractionGroups::all());
                    track.release_height_m = lowest_point(c) - self.params.ground_y_m;
                }
            }
            let rb = &mut self.world.bodies[b.handle];
            let asleep = rb.is_sleeping();
            if b.sleeping && !asleep {
                b.moving_since = t; // woken by a collision
                b.sleeping = false;
            }
            if !asleep && b.phase == Phase::Falling && t - b.moving_since > settle {
                rb.sleep();
            }
            let asleep = rb.is_sleeping();
            if asleep != b.sleeping || (!asleep && t - b.last_key >= key_dt - 1e-9) {
                push_key(track, t, rb);
                b.last_key = t;
            }
            if asleep && !b.sleeping {
                b.sleeping = true;
                track.rest_s = Some(t);
            }
            if track.landed_s.is_none() && b.phase == Phase::Falling {
                // First contact with the ground, or with a piece that has landed.
                let landed = self
                    .world
                    .narrow_phase
                    .contact_pairs_with(b.collider)
                    .any(|c| {
                        let other = if c.collider1 == b.collider {
                            c.collider2
                        } else {
                            c.collider1
                        };
                        c.has_any_active_contact() && grounded.contains(&other)
                    });
                if landed {
                    track.landed_s = Some(t);
                }
            }
        }
    }

    /// The wall collider for step `k`: a skin of `SKIN_CELLS` voxels behind the front-most
    /// voxel of each column of the wall as it was after step `k`.
    fn rebuild_wall(&mut self, state: &State, k: u64) {
        let (l, v) = (&state.lattice, &state.voxels);
        let fallen = &state.pieces.fallen;
        let n_then = fallen[self.next_piece].wall_voxels as usize;
        let cols = l.nx * l.ny;
        let mut front = vec![u32::MAX; cols];
        for i in 0..n_then.min(v.len()) {
            if self.fall_step[i] <= k || v.material[i] == MaterialId::Space as u8 {
                continue;
            }
            let (ix, iy, kz) = l.coords(v.cell[i] as usize);
            let c = ix + l.nx * iy;
            front[c] = front[c].min(kz as u32);
        }
        let mut keys = Vec::new();
        for iy in 0..l.ny {
            for ix in 0..l.nx {
                let f = front[ix + l.nx * iy];
                if f == u32::MAX {
                    continue;
                }
                let end = (f as usize + SKIN_CELLS).min(l.nk());
                for kz in f as usize..end {
                    keys.push(IVector::new(ix as i32, iy as i32, kz as i32));
                }
            }
        }
        if let Some(old) = self.wall.take() {
            self.world.colliders.remove(
                old,
                &mut self.world.islands,
                &mut self.world.bodies,
                &mut self.world.soft_bodies,
                true,
            );
        }
        if keys.is_empty() {
            return;
        }
        let h = l.h as f32;
        let c = ColliderBuilder::voxels(Vector::splat(h), &keys)
            .translation(Vector::new(0.0, 0.0, -(l.margin as f32) * h))
            .friction(self.params.friction as f32)
            .restitution(self.params.restitution as f32);
        self.wall = Some(self.world.colliders.insert_with_parent(
            c,
            self.wall_body,
            &mut self.world.bodies,
        ));
        self.front = front;
    }

    /// Brings the fall step per voxel up to date with the record.
    fn update_fall_steps(&mut self, state: &State) {
        self.fall_step.resize(state.voxels.len(), u64::MAX);
        for p in &state.pieces.fallen[self.fall_step_pieces..] {
            for &v in &p.voxels {
                self.fall_step[v as usize] = p.step;
            }
        }
        self.fall_step_pieces = state.pieces.fallen.len();
    }

    /// Makes fallen piece `index` a body where it fell from (see the module doc).
    fn insert_piece(&mut self, state: &State, index: usize) {
        let (l, v) = (&state.lattice, &state.voxels);
        let piece = &state.pieces.fallen[index];
        // `space` voxels are air (a cavity's volume): no mass, no shape. A piece of nothing
        // else vanishes where it fell.
        let ids: Vec<u32> = piece
            .voxels
            .iter()
            .copied()
            .filter(|&i| v.material[i as usize] != MaterialId::Space as u8)
            .collect();
        if ids.is_empty() {
            let t = self.time_s;
            let x = v.pos[piece.voxels[0] as usize];
            self.tracks.push(FallTrack {
                piece: piece.id,
                start_s: t,
                release_s: Some(t),
                landed_s: Some(t),
                rest_s: Some(t),
                com: x,
                times: vec![t as f32],
                translations: vec![x],
                rotations: vec![[0.0, 0.0, 0.0, 1.0]],
                ..Default::default()
            });
            return;
        }
        let ids = &ids;
        let h = l.h;
        // Mass, centre of mass and inertia tensor of the voxels (cubes of edge h).
        let mut mass = 0.0f64;
        let mut m1 = [0.0f64; 3];
        for &i in ids {
            let m = self.voxel_mass[v.material[i as usize] as usize];
            let x = v.pos[i as usize];
            mass += m;
            for a in 0..3 {
                m1[a] += m * x[a] as f64;
            }
        }
        let com = [m1[0] / mass, m1[1] / mass, m1[2] / mass];
        let mut inertia = [[0.0f64; 3]; 3];
        for &i in ids {
            let m = self.voxel_mass[v.material[i as usize] as usize];
            let x = v.pos[i as usize];
            let r = [
                x[0] as f64 - com[0],
                x[1] as f64 - com[1],
                x[2] as f64 - com[2],
            ];
            let rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
            for a in 0..3 {
                for b in 0..3 {
                    let d = if a == b { rr + h * h / 6.0 } else { 0.0 };
                    inertia[a][b] += m * (d - r[a] * r[b]);
                }
            }
        }
        // Hull of the corners of the piece's surface voxels, relative to the centre of mass.
        let cells: std::collections::HashSet<u32> =
            ids.iter().map(|&i| v.cell[i as usize]).collect();
        let mut pts = Vec::new();
        let (mut zmax, mut lo, mut hi) = (f64::MIN, [usize::MAX; 2], [0usize; 2]);
        for &i in ids {
            let cell = v.cell[i as usize] as usize;
            let (ix, iy, _) = l.coords(cell);
            lo = [lo[0].min(ix), lo[1].min(iy)];
            hi = [hi[0].max(ix), hi[1].max(iy)];
            let x = v.pos[i as usize];
            zmax = zmax.max(x[2] as f64 + h / 2.0);
            let surface = (0..6).any(|k| match l.neighbour(cell, k) {
                None => true,
                Some(n) => !cells.contains(&(n as u32)),
            });
            if !surface {
                continue;
            }
            for c in 0..8 {
                let o = |bit: usize| if c & bit != 0 { 0.5 } else { -0.5 };
                pts.push(Vector::new(
                    (x[0] as f64 + o(1) * h - com[0]) as f32,
                    (x[1] as f64 + o(2) * h - com[1]) as f32,
                    (x[2] as f64 + o(4) * h - com[2]) as f32,
                ));
            }
        }
        let mp = MassProperties::with_inertia_matrix(
            Vector::ZERO,
            mass as f32,
            Matrix::from_cols(
                Vector::new(
                    inertia[0][0] as f32,
                    inertia[1][0] as f32,
                    inertia[2][0] as f32,
                ),
                Vector::new(
                    inertia[0][1] as f32,
                    inertia[1][1] as f32,
                    inertia[2][1] as f32,
                ),
                Vector::new(
                    inertia[0][2] as f32,
                    inertia[1][2] as f32,
                    inertia[2][2] as f32,
                ),
            ),
        );
        let builder = ColliderBuilder::convex_hull(&pts).unwrap_or_else(|| {
            let (mut a, mut b) = (Vector::splat(f32::MAX), Vector::splat(f32::MIN));
            for p in &pts {
                a = a.min(*p);
                b = b.max(*p);
            }
            let half = ((b - a) * 0.5).max(Vector::splat(1e-4));
            ColliderBuilder::cuboid(half.x, half.y, half.z).translation((a + b) * 0.5)
        });
        let collider = builder
            .mass_properties(mp)
            .friction(self.params.friction as f32)
            .restitution(self.params.restitution as f32);
        // How far out it must go: in front of the wall along its way down (the columns of its
        // footprint ±1, from its top down to the bottom of the patch).
        let mut kz_front = u32::MAX;
        for iy in 0..(hi[1] + 2).min(l.ny) {
            for ix in lo[0].saturating_sub(1)..(hi[0] + 2).min(l.nx) {
                kz_front =
                    kz_front.min(self.front.get(ix + l.nx * iy).copied().unwrap_or(u32::MAX));
            }
        }
        let z_front = if kz_front == u32::MAX {
            0.0
        } else {
            (kz_front as f64 - l.margin as f64) * h
        };
        let out = zmax - (z_front - 0.5 * h);
        let v_out = Vector::new(0.0, 0.0, -(self.params.eject_speed_m_s as f32));
        let origin = Vector::new(com[0] as f32, com[1] as f32, com[2] as f32);
        // While it leaves its socket it touches nothing (a kinematic body would crush the
        // debris in its way with infinite mass).
        let (builder, phase, collider) = if out > 0.0 {
            (
                RigidBodyBuilder::kinematic_velocity_based(),
                Phase::Ejecting((com[2] - out) as f32),
                collider.collision_groups(InteractionGroups::none()),
            )
        } else {
            (RigidBodyBuilder::dynamic(), Phase::Falling, collider)
        };
        let handle = self.world.bodies.insert(
            builder
                .translation(origin)
                .linvel(v_out)
                .ccd_enabled(true)
                .build(),
        );
        let collider =
            self.world
                .colliders
                .insert_with_parent(collider, handle, &mut self.world.bodies);
        let act = self.world.bodies[handle].activation_mut();
        act.normalized_linear_threshold = SLEEP_LINEAR;
        act.angular_threshold = SLEEP_ANGULAR_RAD_S;
        act.time_until_sleep = SLEEP_AFTER_S;
        let t = self.time_s;
        let mut track = FallTrack {
            piece: piece.id,
            start_s: t,
            com: [origin.x, origin.y, origin.z],
            mass_kg: mass,
            ..Default::default()
        };
        if phase == Phase::Falling {
            track.release_s = Some(t);
            track.release_height_m =
                lowest_point(&self.world.colliders[collider]) - self.params.ground_y_m;
        }
        push_key(&mut track, t, &self.world.bodies[handle]);
        self.tracks.push(track);
        self.bodies.push(Body {
            track: self.tracks.len() - 1,
            handle,
            collider,
            phase,
            sleeping: false,
            last_key: t,
            moving_since: t,
        });
    }
}

/// Lowest point of a collider's world bounding box (y), m.
fn lowest_point(c: &Collider) -> f64 {
    c.compute_aabb().mins.y as f64
}

fn push_key(track: &mut FallTrack, t: f64, rb: &RigidBody) {
    let p = rb.translation();
    let q = rb.rotation();
    if track.times.last() == Some(&(t as f32)) {
        // One key per time: the latest pose wins.
        track.times.pop();
        track.translations.pop();
        track.rotations.pop();
    }
    track.times.push(t as f32);
    track.translations.push([p.x, p.y, p.z]);
    track.rotations.push([q.x, q.y, q.z, q.w]);
}

/// Advances the fall world of `sim` to its current step (rebuilding it from the fall record
/// when there is none, or when it is ahead of the state), and with `finish` on until every
/// piece rests; returns the tracks. Empty unless `simulation.animate_falls`.
pub fn advance(sim: &mut Simulation, finish: bool) -> &[FallTrack] {
    if !sim.scene.simulation.animate_falls {
        return &[];
    }
    let mut world = sim.state.fall_cache.0.take();
    let stale = world
        .as_ref()
        .is_none_or(|w| w.steps > sim.step_index || (w.finished && w.steps < sim.step_index));
    if stale {
        world = Some(Box::new(FallWorld::new(
            &sim.scene.falls,
            &sim.state.lattice,
            &sim.materials,
            sim.scene.mechanics.gravity_m_s2,
        )));
    }
    let w = world.as_mut().expect("built");
    let fallen = &sim.state.pieces.fallen;
    while w.steps < sim.step_index {
        if !w.moving() {
            // Nothing moves until the next fall: jump to it.
            let next = fallen.get(w.next_piece).map_or(u64::MAX, |p| p.step);
            if next > w.steps {
                w.steps = next.min(sim.step_index);
                w.time_s = w.steps as f64 * w.params.seconds_per_step;
                continue;
            }
        }
        let k = w.steps;
        w.replay_step(&sim.state, k);
    }
    if finish && !w.finished {
        w.finish();
    }
    sim.state.fall_cache.0 = world;
    &sim.state.fall_cache.0.as_ref().expect("kept").tracks
}
