use std::time::Instant;
fn main() {
    let a = nalgebra::Matrix6::<f64>::from_fn(|i, j| (i * 7 + j) as f64 * 0.01);
    let mut b = nalgebra::Matrix6::<f64>::identity();
    let n = 2_000_000;
    let t = Instant::now();
    for _ in 0..n {
        b = std::hint::black_box(&a) * b;
        b *= 0.5;
    }
    let dt = t.elapsed().as_secs_f64();
    println!(
        "6x6 matmul: {:.1} ns each, {:.2} GFlop/s  {}",
        dt / n as f64 * 1e9,
        432.0 * n as f64 / dt / 1e9,
        b[(0, 0)]
    );
}
