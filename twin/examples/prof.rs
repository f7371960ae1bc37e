use std::time::Instant;
use twin::analysis::*;
use twin::model::*;
use twin::*;
fn t(name: &str, mut f: impl FnMut()) {
    for _ in 0..100 { f(); }
    let n = 2000;
    let s = Instant::now();
    for _ in 0..n { f(); }
    println!("{name:30} {:8.2} us", s.elapsed().as_secs_f64() * 1e6 / n as f64);
}
fn main() {
    let p = PlantParams::PAPER; let g = Gains::PAPER_TUNED;
    let l = LoopModel::paper(&p, &g);
    let open = l.open_loop(); let cl = l.closed_loop().unwrap();
    let vel = velocity_plant(&p);
    t("cl poles", || { std::hint::black_box(cl.poles().unwrap()); });
    t("cl grid", || { std::hint::black_box(default_grid(&cl, ResponseKind::Step).unwrap()); });
    let grid = default_grid(&cl, ResponseKind::Step).unwrap();
    println!("grid {:?}", grid);
    t("cl step response", || { std::hint::black_box(step_response(&cl, &grid).unwrap()); });
    t("cl step metrics", || { std::hint::black_box(step_metrics(&cl).unwrap()); });
    t("vel step metrics", || { std::hint::black_box(step_metrics(&vel).unwrap()); });
    t("vel impulse peak", || { std::hint::black_box(impulse_peak(&vel).unwrap()); });
    t("margins", || { std::hint::black_box(margins(&open).unwrap()); });
    t("margins delay", || { std::hint::black_box(margins_with_delay(&open, 0.033).unwrap()); });
    t("delay margin", || { std::hint::black_box(delay_margin_s(&open).unwrap()); });
    t("analyze_loop", || { std::hint::black_box(analyze_loop(&l).unwrap()); });
}
