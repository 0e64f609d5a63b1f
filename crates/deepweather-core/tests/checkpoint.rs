//! Checkpoints restore the state bit for bit, and every kind of damage is refused.

use deepweather_core::checkpoint::FORMAT_VERSION;
use deepweather_core::{preset, CheckpointError, Scene, Simulation};

fn scene(overrides: &[(&str, &str)]) -> Scene {
    let o: Vec<(String, String)> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    Scene::from_toml_str(preset("small-wall").unwrap(), &o).unwrap()
}

/// Resuming at step k and running to n gives the digest of the uninterrupted run to n.
#[test]
fn resume_is_bit_identical() {
    let s = scene(&[]);
    let mut full = Simulation::new(s.clone(), 1).unwrap();
    let mut part = Simulation::new(s.clone(), 2).unwrap();
    for _ in 0..30 {
        full.step();
    }
    for _ in 0..12 {
        part.step();
    }
    let bytes = part.checkpoint_bytes();
    let mut resumed = Simulation::from_checkpoint(s, &bytes, "mem", 2).unwrap();
    assert_eq!(resumed.digest(), part.digest());
    for _ in 12..30 {
        resumed.step();
    }
    assert_eq!(resumed.digest(), full.digest());
}

/// A checkpoint streamed to a file holds exactly the bytes of the checkpoint made in memory,
/// loads back to the same state, and replaces the file before it; a write that fails leaves
/// the old file and no temporary file.
#[test]
fn a_streamed_checkpoint_is_the_checkpoint_in_memory() {
    let s = scene(&[]);
    let mut sim = Simulation::new(s.clone(), 2).unwrap();
    for _ in 0..9 {
        sim.step();
    }
    let dir = std::env::temp_dir().join(format!("dw-ckpt-stream-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.ckpt");
    std::fs::write(
        &path,
        b"an older, longer file than the checkpoint is ever going to be; ".repeat(99_999),
    )
    .unwrap();
    sim.save_checkpoint(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(bytes, sim.checkpoint_bytes());
    let resumed = Simulation::from_checkpoint(s.clone(), &bytes, "run.ckpt", 1).unwrap();
    assert_eq!(resumed.digest(), sim.digest());
    assert!(!dir.join("run.ckpt.tmp").exists());
    // Read back from the file as it streams in: the same state, and damage refused as from
    // bytes in memory.
    let streamed = Simulation::from_checkpoint_file(s.clone(), &path, 2).unwrap();
    assert_eq!(streamed.digest(), sim.digest());
    let damaged = dir.join("damaged.ckpt");
    let from_file = |b: &[u8]| {
        std::fs::write(&damaged, b).unwrap();
        Simulation::from_checkpoint_file(s.clone(), &damaged, 1)
            .err()
            .expect("refused")
    };
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 3] ^= 0x40;
    assert!(matches!(
        from_file(&flipped),
        CheckpointError::Checksum { .. }
    ));
    assert!(matches!(
        from_file(&bytes[..bytes.len() - 7]),
        CheckpointError::Truncated { .. }
    ));
    assert!(matches!(
        from_file(&bytes[..3]),
        CheckpointError::Magic { .. }
    ));
    let e = Simulation::from_checkpoint_file(s, &dir.join("none.ckpt"), 1)
        .err()
        .unwrap();
    assert!(matches!(e, CheckpointError::Io { .. }), "{e}");

    let missing = dir.join("no such folder").join("run.ckpt");
    let e = sim.save_checkpoint(&missing).unwrap_err();
    assert!(matches!(e, CheckpointError::Io { .. }), "{e}");
    assert!(e.to_string().contains("no such folder"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn damaged_checkpoints_are_refused() {
    let s = scene(&[]);
    let sim = Simulation::new(s.clone(), 1).unwrap();
    let good = sim.checkpoint_bytes();
    let load = |b: &[u8]| {
        Simulation::from_checkpoint(s.clone(), b, "ck", 1)
            .err()
            .expect("refused")
    };

    assert!(matches!(
        load(&good[..good.len() - 1]),
        CheckpointError::Truncated { .. }
    ));
    assert!(matches!(load(&good[..5]), CheckpointError::Magic { .. }));
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 1;
    assert!(matches!(load(&flipped), CheckpointError::Checksum { .. }));
    let mut version = good.clone();
    version[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    assert!(matches!(load(&version), CheckpointError::Version { .. }));
    let other = scene(&[("simulation.dt", "0.25")]);
    assert!(matches!(
        Simulation::from_checkpoint(other, &good, "ck", 1)
            .err()
            .unwrap(),
        CheckpointError::Scene { .. }
    ));
    // Steps and threads are not part of the scene's identity.
    let longer = scene(&[("simulation.steps", "99999"), ("simulation.threads", "2")]);
    assert!(Simulation::from_checkpoint(longer, &good, "ck", 1).is_ok());
}

/// The error loading a fuzz target's input, framed as the `checkpoint` fuzz target frames
/// inputs whose first byte is odd (a valid header before the payload).
fn fuzz_input_error(input: &[u8]) -> String {
    let s = scene(&[("patch.h", "0.01")]);
    let bytes = deepweather_core::checkpoint::frame(&s, &input[1..]);
    Simulation::from_checkpoint(s, &bytes, "ck", 1)
        .err()
        .expect("refused")
        .to_string()
}

/// A checkpoint whose lattice has no cells but claims a huge face (found by the `checkpoint`
/// fuzz target) is refused with an error instead of failing to allocate the rain's columns.
#[test]
fn lattice_without_cells_is_refused() {
    let err = fuzz_input_error(include_bytes!("data/fuzz-lattice-without-cells.bin"));
    assert!(err.contains("lattice"), "{err}");
}

/// A checkpoint whose lattice depth and margin overflow when added (found by the `checkpoint`
/// fuzz target) is refused with an error naming both, instead of panicking while the error is
/// written (the test profile checks overflow).
#[test]
fn lattice_whose_depth_overflows_is_refused() {
    let err = fuzz_input_error(include_bytes!("data/fuzz-lattice-dims-overflow.bin"));
    assert!(err.contains("margin) does not match"), "{err}");
}
