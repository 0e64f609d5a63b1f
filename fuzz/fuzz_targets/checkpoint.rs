//! Any bytes given as a checkpoint: loading returns a `CheckpointError` or a consistent state,
//! never panics. Inputs whose first byte is odd get a valid header (so the fuzzer reaches the
//! payload decoder past the checksum).
#![no_main]

use std::sync::OnceLock;

use deepweather_core::{checkpoint, preset, Scene, Simulation};
use libfuzzer_sys::fuzz_target;

fn scene() -> &'static Scene {
    static SCENE: OnceLock<Scene> = OnceLock::new();
    SCENE.get_or_init(|| {
        let o = [("patch.h".to_string(), "0.01".to_string())];
        Scene::from_toml_str(preset("small-wall").expect("preset"), &o).expect("valid")
    })
}

fuzz_target!(|data: &[u8]| {
    let scene = scene();
    let bytes = match data.first() {
        Some(b) if b & 1 == 1 => checkpoint::frame(scene, &data[1..]),
        _ => data.to_vec(),
    };
    if let Ok(mut sim) = Simulation::from_checkpoint(scene.clone(), &bytes, "fuzz", 1) {
        let _ = sim.digest();
        let _ = deepweather_core::numerics::first_nonfinite_in_state(&sim.state);
        sim.step();
    }
});
