//! What `minenav eval` prints: one JSON object (`--json`) or a small aligned table.
//! JSON keys are `<metric>_<statistic>[_aligned]_<unit>`, e.g. `ape_rmse_m`, `ape_rmse_aligned_m`,
//! `rpe_1m_median_m`, `yaw_rmse_deg`; a metric that cannot be computed (too short a path for an
//! RPE, collinear positions for the alignment) is `null`.

use crate::eval::evaluate::Evaluation;
use crate::eval::metrics::Stats;
use serde_json::{Map, Value, json};
use std::fmt::Write;

fn rpe_name(delta_m: f64) -> String {
    format!("rpe_{delta_m}m")
}

fn put_stats(
    map: &mut Map<String, Value>,
    metric: &str,
    infix: &str,
    unit: &str,
    stats: Option<&Stats>,
) {
    let field = |f: fn(&Stats) -> f64| stats.map_or(Value::Null, |s| json!(f(s)));
    for (name, f) in [
        ("rmse", (|s: &Stats| s.rmse) as fn(&Stats) -> f64),
        ("mean", |s| s.mean),
        ("median", |s| s.median),
        ("std", |s| s.std),
        ("min", |s| s.min),
        ("max", |s| s.max),
    ] {
        map.insert(format!("{metric}_{name}{infix}_{unit}"), field(f));
    }
}

/// The `--json` object.
pub fn to_json(ev: &Evaluation) -> Value {
    let mut m = Map::new();
    put_stats(&mut m, "ape", "", "m", Some(&ev.ape_stats));
    put_stats(
        &mut m,
        "ape",
        "_aligned",
        "m",
        ev.ape_aligned_stats.as_ref(),
    );
    for (delta, stats) in &ev.rpe {
        let name = rpe_name(*delta);
        put_stats(&mut m, &name, "", "m", stats.as_ref());
        m.insert(format!("{name}_pairs"), json!(stats.map_or(0, |s| s.count)));
    }
    m.insert("start_end_m".into(), json!(ev.start_end_m));
    // Signed yaw error: its mean is a heading bias; rmse/max of |error| are what hurts.
    m.insert("yaw_rmse_deg".into(), json!(ev.yaw_stats.rmse));
    m.insert("yaw_mean_deg".into(), json!(ev.yaw_stats.mean));
    m.insert("yaw_median_deg".into(), json!(ev.yaw_stats.median));
    m.insert("yaw_std_deg".into(), json!(ev.yaw_stats.std));
    m.insert("yaw_max_abs_deg".into(), json!(ev.yaw_abs_stats.max));
    m.insert(
        "yaw_final_deg".into(),
        json!(ev.yaw_err_deg.last().copied().unwrap_or(0.0)),
    );
    m.insert("pairs".into(), json!(ev.association.len()));
    m.insert("truth_poses".into(), json!(ev.truth_poses));
    m.insert("est_poses".into(), json!(ev.est_poses));
    m.insert("max_diff_s".into(), json!(ev.max_diff_s));
    m.insert("distance_m".into(), json!(ev.distance_travelled_m()));
    m.insert("duration_s".into(), json!(ev.duration_s()));
    m.insert(
        "alignment".into(),
        match &ev.alignment {
            Ok(t) => {
                let q = t.rotation.as_ref().coords;
                json!({
                    "method": "SE(3) Umeyama, no scale (estimate onto truth)",
                    "translation_m": [t.translation.x, t.translation.y, t.translation.z],
                    "quaternion_xyzw": [q.x, q.y, q.z, q.w],
                    "angle_deg": t.rotation.angle().to_degrees(),
                })
            }
            Err(why) => json!({ "method": "none", "error": why }),
        },
    );
    Value::Object(m)
}

/// The human table.
pub fn to_table(ev: &Evaluation) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} pairs (truth {} poses, estimate {}, max Δt {} s), {:.3} m over {:.3} s",
        ev.association.len(),
        ev.truth_poses,
        ev.est_poses,
        ev.max_diff_s,
        ev.distance_travelled_m(),
        ev.duration_s()
    );
    let _ = writeln!(
        out,
        "{:<34} {:>10} {:>10} {:>10} {:>10} {:>10} {:>7}",
        "metric", "rmse", "mean", "median", "std", "max", "n"
    );
    let mut row = |label: &str, stats: Option<&Stats>| {
        let _ = match stats {
            Some(s) => writeln!(
                out,
                "{label:<34} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4} {:>7}",
                s.rmse, s.mean, s.median, s.std, s.max, s.count
            ),
            None => writeln!(out, "{label:<34} {:>10}", "n/a"),
        };
    };
    row("APE trans. [m], no alignment (G)", Some(&ev.ape_stats));
    row(
        "APE trans. [m], SE(3) aligned",
        ev.ape_aligned_stats.as_ref(),
    );
    for (delta, stats) in &ev.rpe {
        row(&format!("RPE trans. [m] per {delta} m"), stats.as_ref());
    }
    row("yaw error [deg] (signed)", Some(&ev.yaw_stats));
    let _ = writeln!(out, "{:<34} {:>10.4}", "start-to-end [m]", ev.start_end_m);
    if let Err(why) = &ev.alignment {
        let _ = writeln!(out, "no SE(3) alignment: {why}");
    }
    out
}
