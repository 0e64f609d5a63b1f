//! Numerical safety (issue #9, `numerics`): a non-finite value is caught at the stage that
//! produced it, quarantined so that it does not spread, reported with stage, step, voxel,
//! cell, material and the parameters to look at, and never written into a checkpoint.
//!
//! No stage is known to produce a non-finite value within the validated parameter ranges, so
//! the values come from the test hook `Simulation::inject_nonfinite` (a NaN written where the
//! stage writes, after it ran) or from the state being poked directly.

use deepweather_core::material::MaterialId;
use deepweather_core::numerics::{first_nonfinite_in_state, FAULT_STAGES};
use deepweather_core::{CheckpointError, Scene, Simulation};

/// A lime-plaster wall 0.15 × 0.15 × 0.08 m (h = 5 mm) with an iron pipe under 10 mm of
/// plaster, corrosion accelerated so that rust grows, the plaster cracks and voxels are
/// created within ~100 steps while the pipe is kept wet; light rain keeps the water stage busy.
const PIPE: &str = r#"
[patch]
size = [0.15, 0.15, 0.08]
h = 0.005
air_margin = 0.02

[[layers]]
material = "lime_plaster"
thickness = 0.08

[[inserts]]
kind = "pipe"
material = "iron"
axis = "y"
outer_diameter = 0.03
wall_thickness = 0.005
position = [0.075, 0.025]

[[climate.phases]]
duration_h = 1000.0
rain_mm_h = 2.0
temperature_c = 12.0

[simulation]
dt = 1.0
steps = 1000
time_acceleration = 4.0e7
"#;

fn pipe_sim(threads: usize) -> Simulation {
    Simulation::new(Scene::from_toml_str(PIPE, &[]).expect("valid"), threads).expect("sim")
}

/// Keeps the iron and rust of the pipe saturated (as a leak would).
fn wet_pipe(s: &mut Simulation) {
    let v = &mut s.state.voxels;
    for i in 0..v.len() {
        let m = v.material[i];
        if m == MaterialId::Iron as u8 || m == MaterialId::Rust as u8 {
            v.saturation[i] = 1.0;
        }
    }
}

/// Steps until a numerical error is recorded (at most `max` steps); returns the steps taken.
fn step_until_error(s: &mut Simulation, max: u64) -> u64 {
    for k in 0..max {
        wet_pipe(s);
        s.step();
        if s.numerical_error().is_some() {
            return k + 1;
        }
    }
    panic!("no numerical error within {max} steps");
}

/// A clean run catches nothing and its checkpoints are written.
#[test]
fn clean_run_catches_nothing() {
    let mut s = pipe_sim(0);
    for _ in 0..120 {
        wet_pipe(&mut s);
        s.step();
    }
    assert!(s.state.events.springs_broken > 0 && s.state.events.created_voxels > 0);
    assert!(s.numerical_error().is_none());
    assert_eq!(s.nonfinite_reports().0, 0);
    assert!(first_nonfinite_in_state(&s.state).is_none());
    let dir = std::env::temp_dir().join(format!("dw-numerics-clean-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    s.save_checkpoint(&dir.join("c.ckpt")).expect("written");
    std::fs::remove_dir_all(&dir).ok();
}

/// For every stage that writes floating-point values, a NaN written where it writes is
/// caught after that very stage, in that step, and named with the voxel's cell and material
/// and the stage's parameters; it is quarantined (the state stays finite, the run goes on) and
/// the checkpoint on disk is left as it was.
#[test]
fn nonfinite_value_is_caught_at_the_stage_that_produced_it() {
    let dir = std::env::temp_dir().join(format!("dw-numerics-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for stage in FAULT_STAGES {
        let mut s = pipe_sim(0);
        s.inject_nonfinite(stage, 3).unwrap();
        let ckpt = dir.join(format!("{stage}.ckpt"));
        for _ in 0..3 {
            wet_pipe(&mut s);
            s.step();
        }
        s.save_checkpoint(&ckpt).expect("a good state is written");
        let good = std::fs::read(&ckpt).unwrap();
        let steps = 3 + step_until_error(&mut s, 200);
        let e = s.numerical_error().unwrap().clone();
        assert_eq!(e.stage, stage, "{}", e.message());
        assert_eq!(e.step, steps, "the step it appeared in: {}", e.message());
        let msg = e.message();
        println!("{msg}");
        assert!(
            msg.contains("produced by stage")
                && msg.contains(&format!("({stage}) in step {steps}")),
            "{msg}"
        );
        assert!(msg.contains("simulation.dt"), "{msg}");
        if let Some(v) = e.voxel {
            let m = MaterialId::from_u8(s.state.voxels.material[v as usize]).unwrap();
            assert_eq!(e.material, Some(m.name()));
            let [x, y, z] = e.cell.unwrap();
            assert!(
                msg.contains(&format!("voxel {v} (cell {x}, {y}, {z}; {})", m.name())),
                "{msg}"
            );
        }
        match stage {
            "springs" => assert!(
                msg.contains("young_modulus_pa") && msg.contains("mechanics.iterations"),
                "{msg}"
            ),
            "breakage" => assert!(msg.contains("tensile_strength_pa"), "{msg}"),
            "water" => assert!(msg.contains("non-finite saturation (NaN)"), "{msg}"),
            _ => {}
        }
        // Quarantined: nothing non-finite is left, and later steps stay clean.
        assert!(first_nonfinite_in_state(&s.state).is_none(), "{stage}");
        for _ in 0..3 {
            wet_pipe(&mut s);
            s.step();
        }
        assert!(first_nonfinite_in_state(&s.state).is_none(), "{stage}");
        assert_eq!(
            s.numerical_error().unwrap().message(),
            msg,
            "the first error is kept"
        );
        // The last good checkpoint stays.
        match s.save_checkpoint(&ckpt) {
            Err(CheckpointError::Unsound { message, .. }) => assert_eq!(message, msg),
            other => panic!("checkpoint after a numerical error: {other:?}"),
        }
        assert_eq!(std::fs::read(&ckpt).unwrap(), good);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The hook refuses stages that write no floating-point values.
#[test]
fn fault_hook_names_the_stages_it_supports() {
    let mut s = pipe_sim(1);
    let e = s.inject_nonfinite("connectivity", 0).unwrap_err();
    assert!(e.contains("water, reactions"), "{e}");
}

/// A non-finite value that reaches the springs from outside (here a rest-length scale poked
/// into the state, outside what expansion wrote) is reported by the springs stage itself,
/// which never stores the non-finite update.
#[test]
fn springs_report_a_nonfinite_update_they_did_not_store() {
    let mut s = pipe_sim(1);
    for _ in 0..5 {
        wet_pipe(&mut s);
        s.step();
    }
    // A plaster voxel the solver moves (pushed by the growing rust; expansion does not
    // rewrite its scale, it does not grow).
    let v = s.state.solver.touched.iter().map(|&v| v as usize);
    let v = v
        .rev()
        .find(|&v| s.state.voxels.material[v] == MaterialId::LimePlaster as u8)
        .expect("plaster moved");
    s.state.solver.rest_scale[v] = f32::NAN;
    step_until_error(&mut s, 20);
    let e = s.numerical_error().unwrap();
    assert_eq!(e.stage, "springs", "{}", e.message());
    assert!(
        e.message().contains("non-finite position"),
        "{}",
        e.message()
    );
    assert!(e.voxel.is_some());
    assert!(s.state.voxels.pos.iter().flatten().all(|x| x.is_finite()));
}

/// A state poked with a non-finite value between steps is caught by the first check that
/// sees it, and a checkpoint of it is refused even before any check ran.
#[test]
fn checkpoint_of_a_nonfinite_state_is_refused() {
    let mut s = pipe_sim(1);
    s.state.voxels.energy[7] = f32::INFINITY;
    let path = std::env::temp_dir().join(format!("dw-numerics-poke-{}.ckpt", std::process::id()));
    match s.save_checkpoint(&path) {
        Err(CheckpointError::Unsound { message, .. }) => {
            assert!(
                message.contains("non-finite energy at voxel 7"),
                "{message}"
            )
        }
        other => panic!("{other:?}"),
    }
    assert!(!path.exists());
}
