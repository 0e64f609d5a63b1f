//! The memory estimate that `Simulation::new` checks against the memory available covers what
//! the simulation really takes. Alone in its test binary (its own process), so the peak
//! resident memory it reads is this test's.

use deepweather_core::{preset, MaterialId, Scene, Simulation};

/// Peak resident memory of this process so far, bytes (Linux `VmHWM`).
fn peak_rss() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The bench scenario (iron, rust and pipe cavities held wet) on standard-wall: the peak over
/// generation, steps with rust growth, cracks and falls, and a checkpoint lies under the
/// estimate, and the estimate is not more than twice it.
#[test]
fn the_memory_estimate_covers_the_simulations_peak() {
    let Some(before) = peak_rss() else {
        eprintln!("no /proc/self/status here: nothing to measure");
        return;
    };
    let scene = Scene::from_toml_str(preset("standard-wall").unwrap(), &[]).unwrap();
    let estimate = scene.memory_estimate_bytes();
    let mut sim = Simulation::new(scene, 2).unwrap();
    let bench = [MaterialId::Iron, MaterialId::Rust, MaterialId::Space];
    for _ in 0..40 {
        sim.saturate(&bench);
        sim.step();
    }
    let path = std::env::temp_dir().join(format!("dw-memory-{}.ckpt", std::process::id()));
    sim.save_checkpoint(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    let peak = peak_rss().unwrap();
    let mb = |b: u64| b as f64 / 1e6;
    eprintln!(
        "estimate {:.1} MB, peak {:.1} MB ({:.1} MB before the scene), {} voxels, {} springs broken",
        mb(estimate),
        mb(peak),
        mb(before),
        sim.state.voxels.len(),
        sim.state.events.springs_broken
    );
    assert!(
        sim.state.events.springs_broken > 0,
        "the scenario must load the solver"
    );
    assert!(
        peak <= estimate,
        "peak {:.1} MB above the estimate {:.1} MB",
        mb(peak),
        mb(estimate)
    );
    assert!(
        estimate <= 2 * peak,
        "estimate {:.1} MB more than twice the peak {:.1} MB",
        mb(estimate),
        mb(peak)
    );
}
