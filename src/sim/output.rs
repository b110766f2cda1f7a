//! Runs a scenario and writes DIR/sensors.mcap, DIR/truth.tum, DIR/config.toml, DIR/truth.json.
//!
//! Generation streams in time windows: each window's messages (IMU, truth, wheels, UWB, GNSS,
//! the LiDAR scans that end in it, cast in parallel) are sorted by receive time and written, so
//! memory holds one window, never the whole run. Every sensor draws from its own RNG stream, so
//! the bytes depend on the seed only.

use super::beacons::BeaconSynth;
use super::gnss::GnssSynth;
use super::imu::ImuSynth;
use super::motion::Motion;
use super::scans::LidarSynth;
use super::scenario::{FaultsSpec, Scenario};
use super::wheels::WheelSynth;
use crate::config::{self, Config};
use crate::earth::EnuFrame;
use crate::eval::TumWriter;
use crate::log::LogWriter;
use crate::sensors::{Measurement, TargetBeacon, TimeNs, TruthPose};
use anyhow::{Context, Result};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Length of one generation window.
const WINDOW_NS: TimeNs = 1_000_000_000;

/// What to run.
#[derive(Clone, Debug, Default)]
pub struct SimOptions {
    /// Skip the LiDARs (fast logs of IMU, wheels, UWB, GNSS, truth).
    pub no_lidar: bool,
    /// Draw a progress bar on stderr.
    pub progress: bool,
}

/// Counts of what was written.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Counts {
    pub imu: u64,
    pub imu_dropped_by_gap: u64,
    pub truth: u64,
    pub wheel: u64,
    pub beacon: u64,
    pub gnss: u64,
    pub lidar_scans: u64,
    pub lidar_scans_dropped: u64,
    pub lidar_points: u64,
}

/// Where the outputs went.
#[derive(Clone, Debug)]
pub struct SimOutput {
    pub dir: PathBuf,
    pub counts: Counts,
    pub duration_s: f64,
}

#[derive(Serialize)]
struct TargetTruth {
    id: u32,
    centre_enu_m: [f64; 3],
    surveyed_enu_m: [f64; 3],
    surveyed_latitude_deg: f64,
    surveyed_longitude_deg: f64,
    surveyed_height_m: f64,
}

/// DIR/truth.json: what the estimator must not be told but tests check against.
#[derive(Serialize)]
struct TruthFile<'a> {
    scenario: &'a str,
    seed: u64,
    start_ns: TimeNs,
    end_ns: TimeNs,
    duration_s: f64,
    static_start_s: f64,
    route_length_m: f64,
    /// Constant biases drawn at the start (I frame), before the random walk.
    gyro_bias_rad_s: [f64; 3],
    accel_bias_mps2: [f64; 3],
    /// Biases at the end of the run (constant + random walk).
    gyro_bias_end_rad_s: [f64; 3],
    accel_bias_end_mps2: [f64; 3],
    wheel_nominal_radius_m: f64,
    wheel_true_radius_m: f64,
    /// True radius / nominal radius: the scale factor the estimator should find.
    wheel_scale_factor: f64,
    t_i_o_translation_m: [f64; 3],
    t_i_o_quaternion_xyzw: [f64; 4],
    targets: Vec<TargetTruth>,
    faults: &'a FaultsSpec,
    lidars_simulated: bool,
    counts: &'a Counts,
    /// `[reality]`'s truth (absent when it is off).
    #[serde(skip_serializing_if = "Option::is_none")]
    reality: Option<RealityTruth>,
}

/// What `[reality]` did: the drawn IMU errors and the true values behind config.toml's.
#[derive(Serialize)]
struct RealityTruth {
    /// E of measured = (I + E)·true, row-major, dimensionless.
    imu_gyro_error_row_major: Option<[f64; 9]>,
    imu_accel_error_row_major: Option<[f64; 9]>,
    /// The Gauss–Markov biases at the end of the run.
    imu_gm_gyro_bias_end_rad_s: Option<[f64; 3]>,
    imu_gm_accel_bias_end_mps2: Option<[f64; 3]>,
    start_position_true_m: [f64; 3],
    start_position_configured_m: [f64; 3],
    wheel_latency_ms: f64,
    wheel_track_true_m: f64,
    wheel_track_configured_m: f64,
    lidars: Vec<LidarTruth>,
}

#[derive(Serialize)]
struct LidarTruth {
    name: String,
    /// The true T_I_L (config.toml has the calibrated one).
    t_i_l_translation_m: [f64; 3],
    t_i_l_quaternion_xyzw: [f64; 4],
    /// Stamp − IMU clock at the same instant, ms.
    time_offset_ms: f64,
}

fn row_major(m: &nalgebra::Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[3 * r + c] = m[(r, c)];
        }
    }
    out
}

fn reality_truth(
    scenario: &Scenario,
    motion: &Motion,
    imu: &ImuSynth,
    config: &Config,
) -> Option<RealityTruth> {
    let s = &scenario.spec;
    if s.reality.is_off() {
        return None;
    }
    let e = imu.reality();
    Some(RealityTruth {
        imu_gyro_error_row_major: e.map(|e| row_major(&e.e_gyro)),
        imu_accel_error_row_major: e.map(|e| row_major(&e.e_accel)),
        imu_gm_gyro_bias_end_rad_s: e.map(|e| e.gm_gyro.into()),
        imu_gm_accel_bias_end_mps2: e.map(|e| e.gm_accel.into()),
        start_position_true_m: motion.state_at(0.0).p.into(),
        start_position_configured_m: config.alignment.position_m,
        wheel_latency_ms: s.reality.wheels.latency_ms,
        wheel_track_true_m: s.sensors.wheels.track_m,
        wheel_track_configured_m: config.wheel.track_width_m,
        lidars: s
            .sensors
            .lidars
            .iter()
            .map(|l| {
                let t = l.t_i_l();
                let q = t.rotation.coords;
                LidarTruth {
                    name: l.name.clone(),
                    t_i_l_translation_m: t.translation.vector.into(),
                    t_i_l_quaternion_xyzw: [q.x, q.y, q.z, q.w],
                    time_offset_ms: s.reality.lidar(&l.name).map_or(0.0, |r| r.time_offset_ms),
                }
            })
            .collect(),
    })
}

/// The estimator configuration for this scenario: what a careful integrator would write for
/// this vehicle, i.e. nominal values and configured noise magnitudes, never the drawn truth.
pub fn estimator_config(
    scenario: &Scenario,
    motion: &Motion,
    frame: &EnuFrame,
    beacons: &BeaconSynth,
    with_lidar: bool,
) -> Config {
    let s = &scenario.spec;
    let mut c = Config {
        origin: config::Origin {
            latitude_deg: s.origin.lat_deg,
            longitude_deg: s.origin.lon_deg,
            height_m: s.origin.height_m,
        },
        ..Config::default()
    };
    let imu = &s.sensors.imu;
    c.imu.rate_hz = imu.rate_hz;
    c.imu.gyroscope_noise_density = imu.gyro_noise_density();
    c.imu.accelerometer_noise_density = imu.accel_noise_density();
    c.imu.gyroscope_random_walk = imu.gyro_bias_walk();
    c.imu.accelerometer_random_walk = imu.accel_bias_walk();
    c.imu.gyroscope_bias = imu.gyro_bias();
    c.imu.accelerometer_bias = imu.accel_bias();
    let w = &s.sensors.wheels;
    c.wheel.rate_hz = w.rate_hz;
    c.wheel.pulses_per_revolution = w.pulses_per_rev as f64;
    c.wheel.radius_m = w.nominal_radius_m;
    c.wheel.track_width_m = w.track_m + s.reality.wheels.track_error_m;
    c.wheel.speed_noise = w.speed_noise;
    let t_i_o = scenario.t_i_o();
    c.wheel.extrinsic_t = t_i_o.translation.vector.into();
    c.wheel.extrinsic_r = config::rotation_row_major(&t_i_o.rotation);
    c.alignment.static_duration_s = s.route.static_start_s;
    if s.sensors.gnss.is_some() && s.network.surface.is_some() {
        c.alignment.position_source = config::PositionSource::Gnss;
    } else {
        // An underground start is a surveyed point: the true start of I.
        c.alignment.position_source = config::PositionSource::Configured;
        c.alignment.position_m =
            (motion.state_at(0.0).p + Vector3::from(s.reality.start_position_error_m)).into();
    }
    if let Some(g) = &s.sensors.gnss {
        c.gnss.lever_arm_m = g.lever_arm_m;
    }
    c.enable.gnss = s.sensors.gnss.is_some();
    c.enable.lidar = with_lidar && !s.sensors.lidars.is_empty();
    if with_lidar {
        c.lidars = s
            .sensors
            .lidars
            .iter()
            .map(|l| {
                let t = match s.reality.lidar(&l.name) {
                    Some(r) => r.configured_t_i_l(&l.t_i_l()),
                    None => l.t_i_l(),
                };
                config::LidarConfig {
                    name: l.name.clone(),
                    model: lidar_model_name(l),
                    rate_hz: l.rate_hz,
                    extrinsic_t: t.translation.vector.into(),
                    extrinsic_r: config::rotation_row_major(&t.rotation),
                    address: None,
                    sensor_address: None,
                    metadata: None,
                    command_port: minenav_drivers::livox::control::HAP_CMD_PORT,
                }
            })
            .collect();
        // The target detector's noise model is the LiDARs' range noise (the noisiest one).
        if let Some(sigma) = s
            .sensors
            .lidars
            .iter()
            .map(|l| l.range_noise_m)
            .reduce(f64::max)
            .filter(|&v| v > 0.0)
        {
            c.target_detection.range_sigma_m = sigma;
        }
    }
    c.targets = beacons
        .tags
        .iter()
        .zip(&s.network.targets)
        .map(|(tag, spec)| {
            let g = frame.to_geodetic(&Vector3::from(tag.surveyed));
            config::TargetSurvey {
                id: tag.id,
                latitude_deg: g.lat_deg(),
                longitude_deg: g.lon_deg(),
                height_m: g.h,
                radius_m: spec.radius_m,
            }
        })
        .collect();
    c
}

fn lidar_model_name(l: &super::lidar::spec::LidarSpec) -> String {
    // The serde name ("os1-128", …) is the config's model string.
    serde_json::to_value(l.model)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// Order of kinds within one instant: the IMU sample before everything else measured at the
/// same stamp (a replay propagates to the stamp first).
fn kind_rank(m: &Measurement) -> u8 {
    match m {
        Measurement::Imu(_) => 0,
        Measurement::Truth(_) => 1,
        Measurement::Wheel(_) => 2,
        Measurement::Gnss(_) => 3,
        Measurement::Beacon(_) => 4,
        Measurement::Lidar(_) => 5,
    }
}

/// Runs `scenario` into `dir`.
pub fn simulate(scenario: &Scenario, dir: &Path, opts: &SimOptions) -> Result<SimOutput> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    let s = &scenario.spec;
    let motion = scenario.motion().map_err(|e| scenario.locate_error(&e))?;
    let frame = EnuFrame::new(scenario.origin());
    let with_lidar = !opts.no_lidar && !s.sensors.lidars.is_empty();
    let world = scenario.build_world(&motion)?;
    let mut lidar = if with_lidar {
        Some(LidarSynth::new(scenario, &world, &motion)?)
    } else {
        None
    };

    let mut imu = ImuSynth::new(&s.sensors.imu, s.seed).with_reality(
        &s.reality.imu,
        s.sensors.imu.rate_hz,
        s.seed,
    );
    let mut wheels = WheelSynth::new(&s.sensors.wheels, &s.faults.wheel_slip, s.seed);
    // Latched `latency_ms` before the stamp (not before the run's start).
    let wheel_latency = (s.reality.wheels.latency_ms * 1e6).round() as TimeNs;
    let mut beacons = BeaconSynth::new(s);
    let mut gnss = s
        .sensors
        .gnss
        .map(|g| GnssSynth::new(g, s.network.surface.clone(), s.seed));

    let log = LogWriter::create(&dir.join("sensors.mcap"))?;
    let mut tum = TumWriter::create(dir.join("truth.tum"))?;
    let start = motion.start_ns();
    let end = motion.end_ns();
    let bar = progress_bar(opts.progress, end - start);

    let mut counts = Counts::default();
    // The log is written on its own thread (serialisation and zstd), one window behind the
    // generation, so the writing overlaps the next window's ray casting. Same order, same bytes.
    let (to_writer, batches) = std::sync::mpsc::sync_channel::<Vec<(TimeNs, Measurement)>>(1);
    let (from_writer, spent) = std::sync::mpsc::channel::<Vec<(TimeNs, Measurement)>>();
    std::thread::scope(|scope| -> Result<()> {
        let writer = scope.spawn(move || -> Result<LogWriter> {
            let mut log = log;
            for mut batch in batches {
                for (key, m) in &batch {
                    log.write_received(m, *key)?;
                }
                batch.clear();
                let _ = from_writer.send(batch);
            }
            Ok(log)
        });
        let mut heard: Vec<TargetBeacon> = Vec::new();
        let imu_period = imu.period_ns();
        let wheel_period = wheels.period_ns();
        let mut next_imu = start;
        let mut next_wheel = start;
        let mut next_gnss = start;
        let mut w0 = start;
        while w0 <= end {
            let w1 = (w0 + WINDOW_NS).min(end + 1);
            let mut batch = spent.try_recv().unwrap_or_default();
            while next_imu < w1 {
                let t = next_imu;
                let state = motion.state_at_ns(t);
                let pose = state.pose();
                tum.write(t, &pose)?;
                batch.push((
                    t,
                    Measurement::Truth(TruthPose {
                        t,
                        p_g_i: state.p,
                        q_g_i: UnitQuaternion::from_matrix(&state.rot),
                    }),
                ));
                counts.truth += 1;
                let sample = imu.sample(&motion, &frame, t);
                let rel = motion.rel_s(t);
                if s.faults.imu_gap.iter().any(|g| g.contains(rel)) {
                    counts.imu_dropped_by_gap += 1;
                } else {
                    batch.push((t, Measurement::Imu(sample)));
                    counts.imu += 1;
                }
                next_imu += imu_period;
            }
            while next_wheel < w1 {
                let latched = (next_wheel - wheel_latency).max(start);
                let mut ticks = wheels.sample(&motion, latched);
                ticks.t = next_wheel;
                batch.push((next_wheel, Measurement::Wheel(ticks)));
                counts.wheel += 1;
                next_wheel += wheel_period;
            }
            if let Some(g) = gnss.as_mut() {
                while next_gnss < w1 {
                    if let Some(fix) = g.sample(&motion, &frame, next_gnss) {
                        batch.push((next_gnss, Measurement::Gnss(fix)));
                        counts.gnss += 1;
                    }
                    next_gnss += g.period_ns();
                }
            }
            heard.clear();
            beacons.broadcasts(&motion, &frame, w0, w1, &mut heard);
            counts.beacon += heard.len() as u64;
            batch.extend(heard.iter().map(|b| (b.t, Measurement::Beacon(*b))));
            if let Some(l) = lidar.as_mut() {
                l.scans_ending_in(&motion, w0, w1, &mut batch, &mut counts)?;
            }
            // Stable sort: same stamp and kind keep generation order.
            batch.sort_by_key(|(key, m)| (*key, kind_rank(m)));
            if to_writer.send(batch).is_err() {
                break; // the writer stopped on an error: it is reported below
            }
            bar.set_position((w1 - start).max(0) as u64 / 1_000_000);
            w0 = w1;
        }
        drop(to_writer);
        let log = writer
            .join()
            .map_err(|_| anyhow::anyhow!("the sensor log writer panicked"))??;
        bar.finish_and_clear();
        log.finish()?;
        Ok(())
    })?;
    tum.finish()?;

    let config = estimator_config(scenario, &motion, &frame, &beacons, with_lidar);
    let text = config.to_toml_string()?;
    let header = format!(
        "# Estimator configuration written by `minenav sim` for scenario {}.\n# Nominal values and configured noise magnitudes; the drawn truth is in truth.json.\n",
        scenario.source_name
    );
    std::fs::write(dir.join("config.toml"), header + &text)
        .with_context(|| format!("cannot write {}/config.toml", dir.display()))?;

    let (bias_g_end, bias_a_end) = imu.bias();
    let t_i_o = scenario.t_i_o();
    let q = t_i_o.rotation.coords;
    let truth = TruthFile {
        scenario: &scenario.source_name,
        seed: s.seed,
        start_ns: start,
        end_ns: end,
        duration_s: motion.duration_s(),
        static_start_s: s.route.static_start_s,
        route_length_m: motion.route().length(),
        gyro_bias_rad_s: imu.initial_bias_g.into(),
        accel_bias_mps2: imu.initial_bias_a.into(),
        gyro_bias_end_rad_s: bias_g_end.into(),
        accel_bias_end_mps2: bias_a_end.into(),
        wheel_nominal_radius_m: s.sensors.wheels.nominal_radius_m,
        wheel_true_radius_m: s.sensors.wheels.true_radius(),
        wheel_scale_factor: s.sensors.wheels.true_radius() / s.sensors.wheels.nominal_radius_m,
        t_i_o_translation_m: t_i_o.translation.vector.into(),
        t_i_o_quaternion_xyzw: [q.x, q.y, q.z, q.w],
        targets: beacons
            .tags
            .iter()
            .map(|t| {
                let g = frame.to_geodetic(&Vector3::from(t.surveyed));
                TargetTruth {
                    id: t.id,
                    centre_enu_m: t.centre,
                    surveyed_enu_m: t.surveyed,
                    surveyed_latitude_deg: g.lat_deg(),
                    surveyed_longitude_deg: g.lon_deg(),
                    surveyed_height_m: g.h,
                }
            })
            .collect(),
        faults: &s.faults,
        lidars_simulated: with_lidar,
        counts: &counts,
        reality: reality_truth(scenario, &motion, &imu, &config),
    };
    let json = serde_json::to_string_pretty(&truth).context("cannot serialise truth.json")?;
    std::fs::write(dir.join("truth.json"), json)
        .with_context(|| format!("cannot write {}/truth.json", dir.display()))?;
    Ok(SimOutput {
        dir: dir.to_path_buf(),
        counts,
        duration_s: motion.duration_s(),
    })
}

fn progress_bar(show: bool, total_ns: TimeNs) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::with_draw_target(
        Some(total_ns.max(0) as u64 / 1_000_000),
        indicatif::ProgressDrawTarget::stderr(),
    );
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{spinner} sim [{bar:40}] {pos}/{len} ms simulated ({eta} left)",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}
