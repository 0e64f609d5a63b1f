use deepweather_core::calibrate::*;
fn main() {
    let (_, u, lam) = similarity_solution(7.0);
    let _ = (&u, &lam);
    let t = std::time::Instant::now();
    println!("{:?} {:?}", walk_fit(7.0), t.elapsed());
    println!("{:?}", walk_fit(6.0));
    println!("{:?}", walk_fit(8.0));
}
