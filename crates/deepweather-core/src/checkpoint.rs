//! Checkpoints: the whole state of a run, written atomically and verified on load.
//!
//! Layout (little-endian):
//!
//! | bytes | field |
//! |---|---|
//! | 8 | magic `DWCKPT\r\n` |
//! | 4 | format version ([`FORMAT_VERSION`]) |
//! | 8 | scene hash ([`scene_hash`]) |
//! | 8 | payload length |
//! | 4 | CRC-32 of the payload |
//! | n | payload: bincode of (step, time, state, layout) |
//!
//! A file is written to `NAME.tmp`, fsynced, then renamed over `NAME`, so a reader sees either
//! the old checkpoint or the new one, never a torn file.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::generator::Layout;
use crate::scene::Scene;
use crate::state::State;

/// First bytes of every checkpoint.
pub const MAGIC: [u8; 8] = *b"DWCKPT\r\n";
/// Version of the layout and payload; bumped whenever either changes.
pub const FORMAT_VERSION: u32 = 3;
const HEADER: usize = 8 + 4 + 8 + 8 + 4;

/// Why a checkpoint could not be written or used.
#[derive(Debug, Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a deepweather checkpoint (bad magic number)")]
    Magic { path: String },
    #[error("{path}: truncated checkpoint ({found} bytes, expected {expected})")]
    Truncated {
        path: String,
        found: usize,
        expected: usize,
    },
    #[error(
        "{path}: checkpoint format version {found}, this deepweather reads version {expected}"
    )]
    Version {
        path: String,
        found: u32,
        expected: u32,
    },
    #[error("{path}: checkpoint belongs to another scene (scene hash {found:016x}, expected {expected:016x})")]
    Scene {
        path: String,
        found: u64,
        expected: u64,
    },
    #[error("{path}: corrupted checkpoint (checksum {found:08x}, expected {expected:08x})")]
    Checksum {
        path: String,
        found: u32,
        expected: u32,
    },
    #[error("{path}: corrupted checkpoint ({message})")]
    Decode { path: String, message: String },
    /// Not written: the state is not a good one to resume from (see [`crate::numerics`]).
    #[error("{path}: checkpoint not written, the state is unsound: {message}")]
    Unsound { path: String, message: String },
}

/// What a checkpoint holds.
#[derive(Serialize, Deserialize)]
pub struct Snapshot {
    pub step_index: u64,
    pub time_s: f64,
    pub state: State,
    pub layout: Layout,
}

/// Hash of everything in a scene that determines results: the resolved scene with the run
/// length and thread count (which do not change a step's outcome) cleared.
pub fn scene_hash(scene: &Scene) -> u64 {
    let mut s = scene.clone();
    s.simulation.steps = 0;
    s.simulation.threads = 0;
    crate::digest::bytes(0x5ce7e, s.to_toml().as_bytes())
}

/// Serialises a snapshot into checkpoint bytes.
pub fn encode(scene: &Scene, snapshot: &Snapshot) -> Vec<u8> {
    frame(
        scene,
        &bincode::serialize(snapshot).expect("state serialises"),
    )
}

/// Puts the header (magic, version, scene hash, length, CRC-32) in front of a payload.
pub fn frame(scene: &Scene, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&scene_hash(scene).to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Verifies and decodes checkpoint bytes for `scene`. `path` is for messages only.
pub fn decode(scene: &Scene, bytes: &[u8], path: &str) -> Result<Snapshot, CheckpointError> {
    let path = path.to_string();
    if bytes.len() < 8 || bytes[..8] != MAGIC {
        return Err(CheckpointError::Magic { path });
    }
    if bytes.len() < HEADER {
        return Err(CheckpointError::Truncated {
            path,
            found: bytes.len(),
            expected: HEADER,
        });
    }
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("4 bytes"));
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
    let version = u32_at(8);
    if version != FORMAT_VERSION {
        return Err(CheckpointError::Version {
            path,
            found: version,
            expected: FORMAT_VERSION,
        });
    }
    let hash = u64_at(12);
    let expected_hash = scene_hash(scene);
    if hash != expected_hash {
        return Err(CheckpointError::Scene {
            path,
            found: hash,
            expected: expected_hash,
        });
    }
    let len = u64_at(20);
    let expected_len = (HEADER as u64).saturating_add(len);
    if (bytes.len() as u64) != expected_len {
        return Err(CheckpointError::Truncated {
            path,
            found: bytes.len(),
            expected: expected_len.min(usize::MAX as u64) as usize,
        });
    }
    let payload = &bytes[HEADER..];
    let crc = crc32fast::hash(payload);
    let expected_crc = u32_at(28);
    if crc != expected_crc {
        return Err(CheckpointError::Checksum {
            path,
            found: crc,
            expected: expected_crc,
        });
    }
    let snapshot: Snapshot = bincode::DefaultOptions::new()
        .with_fixint_encoding()
        .allow_trailing_bytes()
        .with_limit(payload.len() as u64)
        .deserialize(payload)
        .map_err(|e| CheckpointError::Decode {
            path: path.clone(),
            message: e.to_string(),
        })?;
    snapshot
        .state
        .check_consistent()
        .map_err(|message| CheckpointError::Decode { path, message })?;
    Ok(snapshot)
}

use bincode::Options;

/// Writes `bytes` to `path` atomically: `path.tmp`, fsync, rename, fsync of the folder.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    };
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)?;
    if let Some(dir) = path.parent() {
        if let Ok(d) = std::fs::File::open(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        }) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// Reads a checkpoint file.
pub fn read(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    })
}
