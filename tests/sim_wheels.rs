//! Wheel ticks: consistent with the TRUE radius (not the nominal one the config states), the
//! outer wheel of a turn rolls track·Δψ further, and a slip burst adds its rotation.

mod sim_support;

use minenav::sensors::{Measurement, WheelTicks};
use sim_support::*;
use std::f64::consts::PI;

fn ticks(dir: &std::path::Path) -> Vec<WheelTicks> {
    read_log(&dir.join("sensors.mcap"))
        .iter()
        .filter_map(|m| {
            if let Measurement::Wheel(w) = m.measurement {
                Some(w)
            } else {
                None
            }
        })
        .collect()
}

#[test]
fn ticks_match_the_true_radius_and_the_turn() {
    let (scenario, out) = run_text(builtin("short-corridor"), "sim-wheels", true);
    let w = &scenario.spec.sensors.wheels;
    let ticks = ticks(&out.dir);
    assert_eq!(
        ticks.len() as f64,
        (out.duration_s * w.rate_hz).floor() + 1.0
    );
    assert!(ticks.windows(2).all(|p| p[1].t - p[0].t == 50_000_000));
    assert!(
        ticks
            .windows(2)
            .all(|p| p[1].left >= p[0].left && p[1].right >= p[0].right),
        "no reversing"
    );
    let last = ticks.last().unwrap();
    let per_pulse = |r: f64| 2.0 * PI * r / w.pulses_per_rev as f64;
    let centre = (last.left + last.right) as f64 / 2.0;
    // The flat route: O's path length is the route length.
    let length = scenario.motion().unwrap().route().length();
    let with_true = centre * per_pulse(w.true_radius());
    let with_nominal = centre * per_pulse(w.nominal_radius_m);
    eprintln!(
        "route {length:.4} m, wheels with true radius {with_true:.4} m, with nominal {with_nominal:.4} m"
    );
    // 0.3 % noise per 50 ms interval averages to ~1e-4 over ~600 intervals; quantisation 1 mm.
    assert!((with_true - length).abs() < 0.03, "{with_true} vs {length}");
    assert!(
        (with_nominal - length).abs() > 0.15,
        "the 0.4 % radius error must show"
    );
    // One left turn of 90°: the right wheel rolls track · π/2 more.
    let diff = (last.right - last.left) as f64 * per_pulse(w.true_radius());
    assert!((diff - w.track_m * PI / 2.0).abs() < 0.03, "{diff}");
}

#[test]
fn a_slip_burst_adds_its_rotation_to_that_wheel_only() {
    let base = builtin("short-corridor");
    let slipping = format!(
        "{base}\n[[faults.wheel_slip]]\nstart_s = 15.0\nduration_s = 2.0\nwheel = \"left\"\nextra_rev = 3.0\n"
    );
    let (_, a) = run_text(base, "sim-wheels-noslip", true);
    let (scenario, b) = run_text(&slipping, "sim-wheels-slip", true);
    let (ta, tb) = (ticks(&a.dir), ticks(&b.dir));
    let n = scenario.spec.sensors.wheels.pulses_per_rev as i64;
    let (la, lb) = (ta.last().unwrap(), tb.last().unwrap());
    // Same noise stream: the difference is the slip alone (± the floor of a pulse).
    assert!(
        (lb.left - la.left - 3 * n).abs() <= 1,
        "{} vs {}",
        lb.left - la.left,
        3 * n
    );
    assert_eq!(lb.right, la.right);
    // Before the burst the two runs agree, during it the left wheel runs ahead.
    let at = |t: &[WheelTicks], s: f64| t[(s * 20.0) as usize];
    assert_eq!(at(&ta, 14.9).left, at(&tb, 14.9).left);
    let mid = at(&tb, 16.0).left - at(&ta, 16.0).left;
    assert!((mid - 3 * n / 2).abs() <= 1, "{mid}");
}
