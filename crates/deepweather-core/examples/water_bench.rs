//! Water-stage benchmark on the `standard-wall` preset: runs N steps in one transport mode and
//! prints the water ledger, the iron voxels saturated so far, and the rates the issue asks for
//! (particles processed and continuum cell updates per second of the water stage and per CPU
//! second).
//!
//! `cargo run --release --example water_bench -- [particles|diffusion] [STEPS] [DT_S]`

use deepweather_core::{preset, Scene, Simulation};
use std::time::Instant;
fn cpu_s() -> f64 {
    let t = std::fs::read_to_string("/proc/self/stat").unwrap();
    let f: Vec<&str> = t.rsplit(')').next().unwrap().split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mode = args.get(1).cloned().unwrap_or("particles".into());
    let steps: u64 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(200);
    let dt = args.get(3).cloned().unwrap_or("1.0".into());
    let o = vec![
        ("simulation.transport".to_string(), format!("\"{mode}\"")),
        ("simulation.dt".into(), dt),
    ];
    let scene = Scene::from_toml_str(preset("standard-wall").unwrap(), &o).unwrap();
    let mut sim = Simulation::new(scene, 0).unwrap();
    let t0 = Instant::now();
    let c0 = cpu_s();
    let mut water_s = 0.0;
    for i in 0..steps {
        sim.step();
        water_s += sim.times.last[0].as_secs_f64();
        if (i + 1) % (steps / 10).max(1) == 0 {
            let v = &sim.state.voxels;
            let sat_iron = (0..v.len())
                .filter(|&j| v.material[j] == 5 && v.saturation[j] >= 0.999)
                .count();
            println!("  iron saturated: {sat_iron}");
            let st = sim.stats();
            let g = |k: &str| st.iter().find(|(n, _)| n == k).unwrap().1;
            let c = sim.state.moisture.counters;
            println!("step {} t={:.0}s held={:.4} in={:.4} runoff={:.4} drained={:.4} flight={:.3e} n={} resid={:.3e} ms_water={:.2} parts={} hops={} flights={} cells={} subs={}",
                i + 1, g("time_s"), g("water_held_l"), g("rain_in_l"), g("runoff_l"), g("drained_l"), g("in_flight_l"), sim.state.particles.len(), sim.water_residual_l(), g("ms_water"), c.particles_processed, c.hops, c.flight_substeps, c.cell_updates, c.substeps);
        }
    }
    let c = sim.state.moisture.counters;
    let cpu = cpu_s() - c0;
    println!(
        "cpu {cpu:.1}s: particles/cpu-s {:.3e} hops/cpu-s {:.3e} cells/cpu-s {:.3e}",
        c.particles_processed as f64 / cpu,
        c.hops as f64 / cpu,
        c.cell_updates as f64 / cpu
    );
    println!(
        "total {:?}, water stage {:.3}s; particles/s {:.3e} hops/s {:.3e} cell updates/s {:.3e}",
        t0.elapsed(),
        water_s,
        c.particles_processed as f64 / water_s,
        c.hops as f64 / water_s,
        c.cell_updates as f64 / water_s
    );
    // iron saturation
    let v = &sim.state.voxels;
    let mut n = 0;
    let mut sat = 0;
    let mut maxs = 0.0f32;
    for i in 0..v.len() {
        if v.material[i] == 5 {
            n += 1;
            if v.saturation[i] >= 0.999 {
                sat += 1;
            }
            maxs = maxs.max(v.saturation[i]);
        }
    }
    println!("iron voxels {n}, saturated {sat}, max s {maxs}");
    for p in &sim.state.moisture.params[..5] {
        println!(
            "{:?}",
            (p.d_s_m2_s, p.intake_mm_h, p.walk.curve, p.walk.c_walk)
        );
    }
}
