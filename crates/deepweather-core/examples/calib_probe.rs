use deepweather_core::calibrate::*;
fn main() {
    for b in [4.0, 6.0, 7.0, 8.0] {
        let t = std::time::Instant::now();
        let c = sorptivity_constant(b);
        println!(
            "B={b} c={c:.4} parlange={:.4} ({:?})",
            parlange_constant(b),
            t.elapsed()
        );
    }
    let (_, u, lam) = similarity_solution(7.0);
    for c in candidate_curves() {
        let t = std::time::Instant::now();
        let run = walk_1d(
            &c,
            CALIBRATION_QUANTUM,
            (24.0 * 24.0 / CALIBRATION_QUANTUM) as usize,
            64,
            1,
        );
        let _ = (&u, &lam);
        println!(
            "{c:?} total={:.2} {:?}",
            run.profile.iter().sum::<f64>(),
            t.elapsed()
        );
    }
    let t = std::time::Instant::now();
    println!("{:?} {:?}", walk_fit(7.0), t.elapsed());
}
