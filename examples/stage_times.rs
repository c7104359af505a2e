use faer::Mat;
use mpctune::*;
use std::time::Instant;
#[allow(deprecated)]
fn main() {
    if std::env::var("FTZ").is_ok() {
        unsafe {
            std::arch::x86_64::_mm_setcsr(std::arch::x86_64::_mm_getcsr() | 0x8040);
        }
    }
    let robot = MovingSlide::new(MovingSlideParams::default()).unwrap();
    let x = [0.05, -0.03, 0.1, 0.01, 0.02, -0.1];
    let xs = nalgebra::Vector6::from_column_slice(&x);
    let n = 20000;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(robot.discretize(std::hint::black_box(&xs), 0.02).unwrap());
    }
    println!(
        "discretize {:.2} us",
        t.elapsed().as_secs_f64() / n as f64 * 1e6
    );
    for solver in [Solver::Qr, Solver::Riccati] {
        for tuned in [false, true] {
            let cfg = ControllerConfig {
                horizon: 10,
                ts: 0.02,
                qy: Mat::identity(3, 3),
                qu: Mat::from_fn(4, 4, |i, j| if i == j { 1e-8 } else { 0.0 }),
                qf: None,
                tuning: if tuned {
                    Some(CovarianceTuning {
                        phi: 1e7,
                        ..Default::default()
                    })
                } else {
                    None
                },
                solver,
                u_min: None,
                u_max: None,
                on_invalid: OnInvalid::Raise,
            };
            let mut c = Controller::new(AnyModel::MovingSlide(robot.clone()), cfg).unwrap();
            let w = [0.01, 0.0, 0.0];
            let (a, b) = robot.discretize(&xs, 0.02).unwrap();
            let am = Mat::from_fn(6, 6, |i, j| a[(i, j)]);
            let bm = Mat::from_fn(6, 4, |i, j| b[(i, j)]);
            let t = Instant::now();
            for _ in 0..n {
                std::hint::black_box(c.step(&x, &w, None, None).unwrap());
            }
            let full = t.elapsed().as_secs_f64() / n as f64 * 1e6;
            let t = Instant::now();
            for _ in 0..n {
                std::hint::black_box(
                    c.step(&x, &w, Some((am.as_ref(), bm.as_ref())), None)
                        .unwrap(),
                );
            }
            let given = t.elapsed().as_secs_f64() / n as f64 * 1e6;
            println!(
                "{solver:?} tuned={tuned}: full step {full:.2} us, with given A,B {given:.2} us"
            );
        }
    }
}
