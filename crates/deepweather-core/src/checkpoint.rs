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
//! the old checkpoint or the new one, never a torn file. [`write`] streams the payload to the
//! file as it is serialised (its CRC filled in after), so writing a checkpoint takes a
//! buffer's worth of memory, not the state's two or three times over.

use std::io::{Read, Seek, SeekFrom, Write};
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

/// A [`Snapshot`] of borrowed parts: serialises to the same bytes, without a copy of the
/// state.
#[derive(Serialize)]
pub struct SnapshotRef<'a> {
    pub step_index: u64,
    pub time_s: f64,
    pub state: &'a State,
    pub layout: &'a Layout,
}

/// Hash of everything in a scene that determines results: the resolved scene with the run
/// length and thread count (which do not change a step's outcome) cleared.
pub fn scene_hash(scene: &Scene) -> u64 {
    let mut s = scene.clone();
    s.simulation.steps = 0;
    s.simulation.threads = 0;
    crate::digest::bytes(0x5ce7e, s.to_toml().as_bytes())
}

/// Serialises a snapshot into checkpoint bytes (the bytes [`write`] puts in a file).
pub fn encode(scene: &Scene, snapshot: &SnapshotRef) -> Vec<u8> {
    frame(
        scene,
        &bincode::serialize(snapshot).expect("state serialises"),
    )
}

/// The header (magic, version, scene hash, length, CRC-32) of a payload of `len` bytes.
fn header(scene: &Scene, len: u64, crc: u32) -> [u8; HEADER] {
    let mut out = [0u8; HEADER];
    out[..8].copy_from_slice(&MAGIC);
    out[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[12..20].copy_from_slice(&scene_hash(scene).to_le_bytes());
    out[20..28].copy_from_slice(&len.to_le_bytes());
    out[28..].copy_from_slice(&crc.to_le_bytes());
    out
}

/// Puts the header (magic, version, scene hash, length, CRC-32) in front of a payload.
pub fn frame(scene: &Scene, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(&header(
        scene,
        payload.len() as u64,
        crc32fast::hash(payload),
    ));
    out.extend_from_slice(payload);
    out
}

/// A reader or writer that keeps the CRC-32 and the count of the bytes passing through it.
struct Hashed<T> {
    inner: T,
    crc: crc32fast::Hasher,
    len: u64,
}

impl<T> Hashed<T> {
    fn new(inner: T) -> Hashed<T> {
        Hashed {
            inner,
            crc: crc32fast::Hasher::new(),
            len: 0,
        }
    }

    fn pass(&mut self, bytes: &[u8]) {
        self.crc.update(bytes);
        self.len += bytes.len() as u64;
    }
}

impl<W: Write> Write for Hashed<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pass(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<R: Read> Read for Hashed<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.pass(&buf[..n]);
        Ok(n)
    }
}

/// Writes `snapshot` as a checkpoint file at `path`, atomically (as [`replace_atomic`]): the
/// header, then the payload serialised straight into the file through a buffer (hashed a
/// buffer at a time on its way out), then its length and CRC-32 written into the header. The
/// file holds exactly the bytes of [`encode`].
pub fn write(path: &Path, scene: &Scene, snapshot: &SnapshotRef) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    };
    replace_atomic(path, |file| {
        file.write_all(&header(scene, 0, 0)).map_err(io)?;
        let mut out = std::io::BufWriter::with_capacity(1 << 20, Hashed::new(&mut *file));
        bincode::serialize_into(&mut out, snapshot).map_err(|e| match *e {
            bincode::ErrorKind::Io(source) => io(source),
            e => panic!("state serialises: {e}"),
        })?;
        let checked = out.into_inner().map_err(|e| io(e.into_error()))?;
        let (len, crc) = (checked.len, checked.crc.finalize());
        file.seek(SeekFrom::Start(20)).map_err(io)?;
        file.write_all(&header(scene, len, crc)[20..]).map_err(io)
    })
}

/// Verifies and decodes checkpoint bytes for `scene`. `path` is for messages only.
pub fn decode(scene: &Scene, bytes: &[u8], path: &str) -> Result<Snapshot, CheckpointError> {
    read_from(scene, bytes, bytes.len() as u64, path)
}

/// Reads, verifies and decodes the checkpoint file at `path` for `scene`. The payload is
/// decoded as it is read, through a buffer (hashed a buffer at a time), so loading takes the
/// state's memory, not the file's besides.
pub fn read_file(scene: &Scene, path: &Path) -> Result<Snapshot, CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let size = file.metadata().map_err(io)?.len();
    read_from(scene, file, size, &path.display().to_string())
}

/// Verifies and decodes a checkpoint of `size` bytes read from `input`: the header (magic,
/// version, scene, length against `size`), then the payload, decoded as it streams in and
/// checked against its CRC-32 once all of it is read. A payload whose CRC does not match is
/// refused as corrupted (`Checksum`) whether or not it decoded.
fn read_from(
    scene: &Scene,
    mut input: impl Read,
    size: u64,
    path: &str,
) -> Result<Snapshot, CheckpointError> {
    let path = path.to_string();
    let io = |source| CheckpointError::Io {
        path: path.clone(),
        source,
    };
    let mut bytes = [0u8; HEADER];
    let got = (size as usize).min(HEADER);
    input.read_exact(&mut bytes[..got]).map_err(io)?;
    if got < 8 || bytes[..8] != MAGIC {
        return Err(CheckpointError::Magic { path });
    }
    if got < HEADER {
        return Err(CheckpointError::Truncated {
            path,
            found: got,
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
    if size != expected_len {
        return Err(CheckpointError::Truncated {
            path,
            found: size.min(usize::MAX as u64) as usize,
            expected: expected_len.min(usize::MAX as u64) as usize,
        });
    }
    let mut payload = std::io::BufReader::with_capacity(
        (len as usize).clamp(1, 1 << 20),
        Hashed::new(input.take(len)),
    );
    let decoded: Result<Snapshot, _> = bincode::DefaultOptions::new()
        .with_fixint_encoding()
        .allow_trailing_bytes()
        .with_limit(len)
        .deserialize_from(&mut payload);
    // The rest of the payload (what the decoder left, all of it if it stopped early), so that
    // the CRC covers every byte.
    std::io::copy(&mut payload, &mut std::io::sink()).map_err(io)?;
    let crc = payload.into_inner().crc.finalize();
    let expected_crc = u32_at(28);
    if crc != expected_crc {
        return Err(CheckpointError::Checksum {
            path,
            found: crc,
            expected: expected_crc,
        });
    }
    let snapshot = decoded.map_err(|e| CheckpointError::Decode {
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

/// Replaces `path` by what `fill` writes: into `NAME.tmp` beside it, fsynced, renamed over
/// `path`, then the folder fsynced. A failed write leaves `path` as it was and removes the
/// temporary file.
fn replace_atomic(
    path: &Path,
    fill: impl FnOnce(&mut std::fs::File) -> Result<(), CheckpointError>,
) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    let tmp = path.with_file_name(name);
    let written = std::fs::File::create(&tmp).map_err(io).and_then(|mut f| {
        fill(&mut f)?;
        f.sync_all().map_err(io)
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A write that fails part way leaves the file it was to replace as it was and no
    /// temporary file; one that succeeds replaces it whole.
    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let dir = std::env::temp_dir().join(format!("dw-replace-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.ckpt");
        let tmp = dir.join("run.ckpt.tmp");
        std::fs::write(&path, b"old").unwrap();
        let e = replace_atomic(&path, |f| {
            f.write_all(b"half of the new").unwrap();
            assert!(tmp.exists());
            Err(CheckpointError::Magic {
                path: "stopped".into(),
            })
        })
        .unwrap_err();
        assert!(matches!(e, CheckpointError::Magic { .. }));
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert!(!tmp.exists());
        replace_atomic(&path, |f| f.write_all(b"new").map_err(|_| unreachable!())).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert!(!tmp.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
