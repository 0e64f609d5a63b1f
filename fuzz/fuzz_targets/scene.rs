//! Any bytes given as a scene file: parsing and validation return a `SceneError` or a scene,
//! never panic; a valid scene's resolved TOML parses back to the same scene.
#![no_main]

use deepweather_core::Scene;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(scene) = Scene::from_toml_bytes(data, &[]) {
        let again = Scene::from_toml_str(&scene.to_toml(), &[]).expect("resolved scene re-parses");
        assert_eq!(again, scene);
        let _ = scene.memory_estimate_bytes();
    }
});
