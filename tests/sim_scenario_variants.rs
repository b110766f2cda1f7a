//! The roadway-500m variants of scenarios/variants/ (issue 12's accuracy and speed runs) load,
//! and differ from roadway-500m only in what each is about: same seed, route and world, so
//! their runs compare.

mod sim_support;

use minenav::sim::Scenario;
use minenav::sim::lidar::spec::LidarModel;
use minenav::sim::scenario::ImuGrade;
use sim_support::builtin;

/// Every leaf of a TOML document as (dotted path, value), arrays of tables indexed.
fn leaves(prefix: &str, v: &toml::Value, out: &mut Vec<(String, toml::Value)>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaves(&p, x, out);
            }
        }
        toml::Value::Array(a) if a.iter().all(|x| x.is_table()) && !a.is_empty() => {
            for (i, x) in a.iter().enumerate() {
                leaves(&format!("{prefix}[{i}]"), x, out);
            }
        }
        _ => out.push((prefix.to_string(), v.clone())),
    }
}

/// Paths whose value differs between the base and the variant (or exist in one only).
fn differing(base: &str, variant: &str) -> Vec<String> {
    let (mut a, mut b) = (Vec::new(), Vec::new());
    leaves("", &base.parse::<toml::Table>().unwrap().into(), &mut a);
    leaves("", &variant.parse::<toml::Table>().unwrap().into(), &mut b);
    let mut keys: Vec<String> = a.iter().chain(&b).map(|(k, _)| k.clone()).collect();
    keys.sort();
    keys.dedup();
    let get =
        |l: &[(String, toml::Value)], k: &str| l.iter().find(|(p, _)| p == k).map(|x| x.1.clone());
    keys.into_iter()
        .filter(|k| get(&a, k) != get(&b, k))
        .collect()
}

fn variant(name: &str) -> (String, Scenario) {
    let path = format!("scenarios/variants/{name}.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let scenario = Scenario::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
    (text, scenario)
}

#[test]
fn every_variant_loads_and_changes_only_its_own_fields() {
    let base = builtin("roadway-500m");
    let cases: &[(&str, &[&str])] = &[
        ("roadway-500m-tactical", &["sensors.imu.grade"]),
        (
            "roadway-500m-wheel-slip",
            &[
                "faults.wheel_slip[0].duration_s",
                "faults.wheel_slip[0].extra_rev",
                "faults.wheel_slip[0].start_s",
                "faults.wheel_slip[0].wheel",
            ],
        ),
        (
            "roadway-500m-hap",
            &[
                "sensors.lidars[0].columns",
                "sensors.lidars[0].model",
                "sensors.lidars[1].columns",
                "sensors.lidars[1].model",
            ],
        ),
        (
            "roadway-500m-1024",
            &["sensors.lidars[0].columns", "sensors.lidars[1].columns"],
        ),
        (
            "roadway-500m-demo",
            &[
                "sensors.lidars[0].model",
                "sensors.lidars[1].body_box.max_m",
                "sensors.lidars[1].body_box.min_m",
                "sensors.lidars[1].columns",
                "sensors.lidars[1].model",
                "sensors.lidars[1].name",
                "sensors.lidars[1].rate_hz",
                "sensors.lidars[1].rpy_deg",
                "sensors.lidars[1].translation_m",
            ],
        ),
    ];
    let reference = Scenario::load("roadway-500m").unwrap();
    for (name, expected) in cases {
        let (text, scenario) = variant(name);
        let mut got = differing(base, &text);
        got.retain(|k| k != "description");
        assert_eq!(&got, expected, "{name}");
        assert_eq!(scenario.spec.seed, reference.spec.seed, "{name}");
        assert_eq!(
            scenario.motion().unwrap().duration_s(),
            reference.motion().unwrap().duration_s(),
            "{name}"
        );
    }
}

/// The reality variants (issue 20) change only `[reality]`, the decoys and their windows, and
/// the LiDARs' dropout probability; every effect of `[reality]` is on.
#[test]
fn the_reality_variants_differ_only_in_reality_decoys_and_dropouts() {
    for (base, name) in [
        ("roadway-500m", "roadway-500m-reality"),
        ("parallel-roadways", "parallel-roadways-reality"),
    ] {
        let (text, scenario) = variant(name);
        let got = differing(builtin(base), &text);
        let foreign: Vec<_> = got
            .iter()
            .filter(|k| {
                !(k.starts_with("reality.")
                    || k.starts_with("faults.decoy[")
                    || k.starts_with("network.decoys[")
                    || (k.starts_with("sensors.lidars[") && k.ends_with("].dropout_probability"))
                    || *k == "description")
            })
            .collect();
        assert!(foreign.is_empty(), "{name}: {foreign:?}");
        let reference = Scenario::load(base).unwrap();
        assert_eq!(scenario.spec.seed, reference.spec.seed, "{name}");
        assert_eq!(
            scenario.motion().unwrap().duration_s(),
            reference.motion().unwrap().duration_s(),
            "{name}"
        );
        let r = &scenario.spec.reality;
        let i = &r.imu;
        assert!(
            i.gyro_scale_factor_ppm > 0.0
                && i.accel_scale_factor_ppm > 0.0
                && i.misalignment_urad > 0.0
                && i.gyro_bias_instability_deg_per_h > 0.0
                && i.accel_bias_instability_ug > 0.0
                && i.bias_correlation_time_s > 0.0,
            "{name}: {i:?}"
        );
        assert!(r.wheels.latency_ms > 0.0 && r.wheels.track_error_m != 0.0);
        assert!(r.start_position_error_m.iter().any(|v| *v != 0.0));
        assert!(!r.movers.is_empty());
        for l in &scenario.spec.sensors.lidars {
            let e = r
                .lidar(&l.name)
                .unwrap_or_else(|| panic!("{name}: {}", l.name));
            assert!(e.time_offset_ms != 0.0 && e.dust_fraction > 0.0);
            assert!(e.mixed_pixel_probability > 0.0);
            assert!(e.calibration_error.rpy_deg.iter().all(|v| *v != 0.0));
            assert!(l.dropout_probability > 0.0);
        }
        assert!(!scenario.spec.faults.decoy.is_empty());
    }
}

#[test]
fn variants_say_what_they_are_about() {
    let (_, s) = variant("roadway-500m-tactical");
    assert_eq!(s.spec.sensors.imu, ImuGrade::Tactical.figures());

    let (_, s) = variant("roadway-500m-hap");
    assert!(
        s.spec
            .sensors
            .lidars
            .iter()
            .all(|l| l.model == LidarModel::Hap)
    );

    let (_, s) = variant("roadway-500m-1024");
    assert!(
        s.spec
            .sensors
            .lidars
            .iter()
            .all(|l| l.model == LidarModel::Os1_128 && l.columns == Some(1024))
    );

    // The slip window is on the first straight at cruise speed, and the extra turn is 20 % of
    // what the left wheel turns there.
    let (_, s) = variant("roadway-500m-wheel-slip");
    let slip = s.spec.faults.wheel_slip[0];
    let motion = s.motion().unwrap();
    let r = s.spec.sensors.wheels.true_radius();
    let track = s.spec.sensors.wheels.track_m;
    let steps = 1000;
    let mut rev = 0.0;
    for k in 0..steps {
        let t = slip.start_s + slip.duration_s * (k as f64 + 0.5) / steps as f64;
        let (left, right) = motion.wheel_speeds(t, track);
        assert!(
            (left - 3.0).abs() < 1e-6 && (right - 3.0).abs() < 1e-6,
            "t = {t}: {left}, {right} m/s"
        );
        rev += left * slip.duration_s / steps as f64 / (2.0 * std::f64::consts::PI * r);
    }
    assert!(
        (slip.extra_rev / rev - 0.2).abs() < 1e-3,
        "extra {} rev over {rev} rev",
        slip.extra_rev
    );
}

/// The second drives (issue 18, localization) keep roadway-500m's world and change the route,
/// its speed and the seed; the relined one adds its three boxes after the base's one.
#[test]
fn the_second_drives_change_only_route_seed_and_the_relined_boxes() {
    let base = builtin("roadway-500m");
    for (name, boxes) in [
        ("roadway-500m-second-drive", 0),
        ("roadway-500m-second-drive-relined", 3),
    ] {
        let (text, scenario) = variant(name);
        let got = differing(base, &text);
        let foreign: Vec<_> = got
            .iter()
            .filter(|k| {
                !(k.starts_with("route.waypoints")
                    || *k == "route.speed_mps"
                    || *k == "seed"
                    || *k == "description"
                    || (1..=boxes).any(|i| k.starts_with(&format!("network.clutter.boxes[{i}]"))))
            })
            .collect();
        assert!(foreign.is_empty(), "{name}: {foreign:?}");
        assert_eq!(
            scenario.spec.network.clutter.boxes.len(),
            1 + boxes,
            "{name}"
        );
        assert!(got.iter().any(|k| k == "route.speed_mps"), "{name}");
    }
}
