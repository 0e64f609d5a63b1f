//! Cost of the rigid stages per step on a preset (default `standard-wall`): rigid bricks on,
//! animated falls on, the iron in the face rectangle x 0.3–0.6 m kept wet (as the water stage
//! would once rain reaches the pipe, like `mechanics.rs`'s `preset_report`).
//!
//! `cargo run --release -p deepweather-core --example rigid_cost -- [STEPS] [PRESET] [KEY=VALUE…]`
//! prints, every 25 steps and at the end, the springs stage, its rigid part (`ms_rigid`), brick
//! updates and the falls so far, then the time to replay the falls (rapier) to rest.

use deepweather_core::material::MaterialId;
use deepweather_core::{fall_dynamics, preset, Scene, Simulation};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let steps: u64 = args.first().map_or(300, |s| s.parse().expect("STEPS"));
    let name = args.get(1).map_or("standard-wall", |s| s.as_str());
    let mut overrides = vec![
        ("simulation.rigid_bricks".to_string(), "true".to_string()),
        ("simulation.animate_falls".to_string(), "true".to_string()),
    ];
    for kv in args.iter().skip(2) {
        let (k, v) = kv.split_once('=').expect("KEY=VALUE");
        overrides.push((k.to_string(), v.to_string()));
    }
    let scene = Scene::from_toml_str(preset(name).expect("preset"), &overrides).expect("scene");
    let mut s = Simulation::new(scene, 0).expect("sim");
    println!(
        "{name}: {} voxels, {} rigid bricks, {} threads",
        s.state.voxels.len(),
        s.layout.bricks,
        s.threads()
    );
    let (mut springs, mut rigid, mut updates) = (0.0f64, 0.0f64, 0u64);
    let mut max_rigid = 0.0f64;
    let t0 = std::time::Instant::now();
    for step in 0..steps {
        let v = &mut s.state.voxels;
        for i in 0..v.len() {
            let m = v.material[i];
            let x = v.pos[i][0];
            if (m == MaterialId::Iron as u8 || m == MaterialId::Rust as u8)
                && (0.3..=0.6).contains(&x)
            {
                v.saturation[i] = 1.0;
            }
        }
        s.step();
        let sp = s.times.last[3].as_secs_f64() * 1e3;
        let r = s.state.rigid.last_s * 1e3;
        springs += sp;
        rigid += r;
        max_rigid = max_rigid.max(r);
        updates += s.state.rigid.last_updates;
        if step % 25 == 0 || step + 1 == steps {
            println!(
                "step {step:5}: springs {sp:8.1} ms, rigid {r:7.2} ms ({} brick updates), fallen pieces {}, fallen voxels {}",
                s.state.rigid.last_updates,
                s.state.pieces.fallen.len(),
                s.state.events.fallen_voxels
            );
        }
    }
    let n = steps.max(1) as f64;
    println!(
        "mean per step: springs {:.1} ms, rigid {:.2} ms (max {:.1} ms), {:.1} brick updates; {} bricks rigid; wall {:.1} s",
        springs / n,
        rigid / n,
        max_rigid,
        updates as f64 / n,
        s.state.rigid.bricks.len(),
        t0.elapsed().as_secs_f64()
    );
    let t1 = std::time::Instant::now();
    let tracks = fall_dynamics::advance(&mut s, true).len();
    println!(
        "fall dynamics: {tracks} pieces replayed to rest in {:.2} s ({:.2} ms per step of the run)",
        t1.elapsed().as_secs_f64(),
        t1.elapsed().as_secs_f64() * 1e3 / n
    );
}
