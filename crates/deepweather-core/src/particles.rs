//! Water particles in flight (paper §4.3.1): a struct of arrays, kept in spawn order.

/// Particle flag: walking through porous cells (else in free flight through empty cells).
pub const WALKING: u8 = 1;
/// Particle flag: has entered the wall at least once.
pub const ENTERED: u8 = 2;
/// Particle flag: stuck (no open neighbour to go to); stays in flight until the geometry
/// around it changes.
pub const STUCK: u8 = 4;

/// Rain particles in flight or walking, struct of arrays. Order is spawn order (stable), so
/// processing them in index order is deterministic.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParticleSet {
    /// Serial number (keys the particle's random stream).
    pub id: Vec<u64>,
    /// Position in patch coordinates, m (free flight).
    pub pos: Vec<[f32; 3]>,
    /// Velocity, m/s (free flight).
    pub vel: Vec<[f32; 3]>,
    /// Water carried, litres (p_w of paper Eq. 5, less what it deposited).
    pub water_l: Vec<f64>,
    /// Lattice cell it is in (walking).
    pub cell: Vec<u32>,
    /// Re-entries left at the surface it landed on (ponded intake, docs/MODEL.md).
    pub tries: Vec<u16>,
    /// `WALKING`, `ENTERED`, `STUCK`.
    pub flags: Vec<u8>,
}

impl ParticleSet {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// Water in flight, litres.
    pub fn water_l(&self) -> f64 {
        self.water_l.iter().sum()
    }

    /// Appends a particle in free flight.
    pub fn push(&mut self, id: u64, pos: [f32; 3], vel: [f32; 3], water_l: f64) {
        self.id.push(id);
        self.pos.push(pos);
        self.vel.push(vel);
        self.water_l.push(water_l);
        self.cell.push(u32::MAX);
        self.tries.push(0);
        self.flags.push(0);
    }

    /// Keeps the particles for which `keep[i]` is true, in order.
    pub fn retain(&mut self, keep: &[bool]) {
        let mut j = 0;
        for (i, &k) in keep.iter().enumerate().take(self.len()) {
            if k {
                self.id[j] = self.id[i];
                self.pos[j] = self.pos[i];
                self.vel[j] = self.vel[i];
                self.water_l[j] = self.water_l[i];
                self.cell[j] = self.cell[i];
                self.tries[j] = self.tries[i];
                self.flags[j] = self.flags[i];
                j += 1;
            }
        }
        self.id.truncate(j);
        self.pos.truncate(j);
        self.vel.truncate(j);
        self.water_l.truncate(j);
        self.cell.truncate(j);
        self.tries.truncate(j);
        self.flags.truncate(j);
    }
}
