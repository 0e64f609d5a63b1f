use deepweather_core::material::{default_params, MaterialId};
use deepweather_core::validate::*;
fn main() {
    let name = std::env::args().nth(1).unwrap_or("lime_plaster".into());
    let m = MaterialId::from_name(&name).unwrap();
    let t = std::time::Instant::now();
    let v = validate_moisture(
        m,
        &default_params(m),
        &ValidationConfig {
            lateral: std::env::var("LAT")
                .map(|v| v.parse().unwrap())
                .unwrap_or(12),
            quantum: std::env::var("Q")
                .map(|v| v.parse().unwrap())
                .unwrap_or(0.125),
            ..Default::default()
        },
    );
    println!("{}", serde_json::to_string_pretty(&v.summary).unwrap());
    println!("{:?}", t.elapsed());
    let n = v.profiles.time_s.len() / 4;
    for j in 0..4 {
        let r = &v.profiles;
        println!("t={:.0}", r.time_s[j * n]);
        for i in (0..n).step_by(3) {
            print!(
                "{:.3}/{:.3} ",
                r.theta_particles[j * n + i],
                r.theta_continuum[j * n + i]
            );
        }
        println!();
    }
}
