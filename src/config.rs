//! The estimator's configuration: one TOML file (the shipped `config.toml` documents every key
//! with its unit and default). Raw TOML → typed `Config` (serde, unknown keys rejected) →
//! `validate()` (ranges); every error names the key, its line and what is allowed.
//!
//! Key names follow what LiDAR-inertial users know (Kalibr's noise densities, FAST-LIO's
//! `extrinsic_T`/`extrinsic_R`, `filter_size_surf`, `max_iteration`), all in SI units.

use anyhow::{Context, Result, bail};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Standard gravity for datasheet units (µg): 9.80665 m/s².
pub const G0: f64 = 9.806_65;
/// One degree per hour in rad/s.
pub const DEG_PER_HOUR: f64 = std::f64::consts::PI / 180.0 / 3600.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Geodetic origin of G (WGS-84).
    pub origin: Origin,
    #[serde(default)]
    pub imu: ImuConfig,
    #[serde(default)]
    pub wheel: WheelConfig,
    #[serde(default)]
    pub alignment: AlignmentConfig,
    #[serde(default)]
    pub filter: FilterConfig,
    #[serde(default)]
    pub gnss: GnssConfig,
    #[serde(default)]
    pub enable: EnableConfig,
    #[serde(default)]
    pub target_detection: crate::targets::DetectorConfig,
    #[serde(default)]
    pub lidar_odometry: crate::lidar::OdometryConfig,
    #[serde(default)]
    pub backend: crate::backend::BackendConfig,
    #[serde(default, rename = "lidar", skip_serializing_if = "Vec::is_empty")]
    pub lidars: Vec<LidarConfig>,
    #[serde(default, rename = "target", skip_serializing_if = "Vec::is_empty")]
    pub targets: Vec<TargetSurvey>,
    /// The UWB receiver that hears the targets' tags (live only).
    #[serde(default, skip_serializing)]
    pub uwb: UwbConfig,
    /// `minenav run`: what it publishes where.
    #[serde(default, skip_serializing)]
    pub daemon: DaemonConfig,
    /// The global map: resolution and the files a replay writes.
    #[serde(default, skip_serializing)]
    pub map: crate::map::MapConfig,
    /// The live Foxglove view (`minenav run`, `minenav replay --view`).
    #[serde(default, skip_serializing)]
    pub view: crate::runtime::view::ViewConfig,
    /// `minenav run`'s recording of its sensor inputs.
    #[serde(default, skip_serializing)]
    pub record: crate::runtime::recorder::RecordConfig,
    /// Mapping, or localizing on a saved map.
    #[serde(default, skip_serializing)]
    pub mode: crate::localize::ModeConfig,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Origin {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    /// Ellipsoidal height in m.
    pub height_m: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    /// Nominal sample rate in Hz.
    pub rate_hz: f64,
    /// Angle random walk, rad/s/√Hz.
    pub gyroscope_noise_density: f64,
    /// Gyro bias random walk, rad/s²/√Hz.
    pub gyroscope_random_walk: f64,
    /// Velocity random walk, m/s²/√Hz.
    pub accelerometer_noise_density: f64,
    /// Accelerometer bias random walk, m/s³/√Hz.
    pub accelerometer_random_walk: f64,
    /// 1σ of the turn-on gyro bias, rad/s.
    pub gyroscope_bias: f64,
    /// 1σ of the turn-on accelerometer bias, m/s².
    pub accelerometer_bias: f64,
    /// A gap between samples longer than this (s) is bridged and counted.
    pub max_gap_s: f64,
    /// Serial device of the M-SINS (`minenav run`); none: no live IMU.
    #[serde(skip_serializing)]
    pub device: Option<String>,
    /// Line rate of `device`, bit/s.
    #[serde(skip_serializing)]
    pub baud: u32,
    /// Protocol on `device`: "kvh" (KVH 1750/1775 binary messages).
    #[serde(skip_serializing)]
    pub protocol: String,
    /// `[imu.kvh]`: the KVH message format the unit is set to.
    #[serde(skip_serializing)]
    pub kvh: minenav_drivers::kvh::KvhConfig,
}

impl Default for ImuConfig {
    /// The paper's Table 2 M-SINS: 0.015 °/h, 50 µg, 0.002 °/√h, 50 µg/√Hz, 100 Hz.
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            gyroscope_noise_density: 0.002 * std::f64::consts::PI / 180.0 / 60.0,
            gyroscope_random_walk: 1e-10,
            accelerometer_noise_density: 50e-6 * G0,
            accelerometer_random_walk: 1e-6,
            gyroscope_bias: 0.015 * DEG_PER_HOUR,
            accelerometer_bias: 50e-6 * G0,
            max_gap_s: 0.1,
            device: None,
            baud: 921_600,
            protocol: "kvh".into(),
            kvh: minenav_drivers::kvh::KvhConfig::default(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WheelConfig {
    pub rate_hz: f64,
    pub pulses_per_revolution: f64,
    /// Nominal wheel radius, m (the filter estimates a scale factor on it).
    pub radius_m: f64,
    pub track_width_m: f64,
    /// 1σ speed noise as a fraction of the speed.
    pub speed_noise: f64,
    /// 1σ floor of the speed noise, m/s (quantisation of the pulse count).
    pub speed_noise_floor_mps: f64,
    /// 1σ of the non-holonomic constraints (lateral and vertical speed of O), m/s.
    pub nonholonomic_sigma_mps: f64,
    /// 1σ of the initial wheel scale factor error (fraction).
    pub scale_factor_sigma: f64,
    /// Random walk of the scale factor, 1/√s.
    pub scale_factor_random_walk: f64,
    /// χ² gate on the 3-dof wheel residual (16.27 = 99.9 %).
    pub gate_chi2: f64,
    /// After this long of uninterrupted gate rejections the filter, not the wheels, is taken to
    /// be wrong: its covariance is inflated and the wheel speed used again, s.
    pub gate_recovery_s: f64,
    /// Translation of O in I (`T_I_O`), m.
    #[serde(rename = "extrinsic_T")]
    pub extrinsic_t: [f64; 3],
    /// Rotation of O in I (`R_I_O`), row-major.
    #[serde(rename = "extrinsic_R")]
    pub extrinsic_r: [f64; 9],
    /// `[wheel.can]`: the SocketCAN interface and where the counters are in its frames
    /// (`minenav run`); none: no live wheels.
    #[serde(skip_serializing)]
    pub can: Option<minenav_drivers::can::WheelsConfig>,
    /// A candump log (`candump -l`) played in place of the bus, with `[wheel.can]`'s signals.
    #[serde(skip_serializing)]
    pub candump: Option<std::path::PathBuf>,
}

impl Default for WheelConfig {
    fn default() -> Self {
        Self {
            rate_hz: 20.0,
            pulses_per_revolution: 2048.0,
            radius_m: 0.4,
            track_width_m: 1.6,
            speed_noise: 0.003,
            speed_noise_floor_mps: 0.005,
            nonholonomic_sigma_mps: 0.02,
            scale_factor_sigma: 0.01,
            scale_factor_random_walk: 1e-5,
            gate_chi2: 16.27,
            gate_recovery_s: 3.0,
            extrinsic_t: [0.0; 3],
            extrinsic_r: IDENTITY9,
            can: None,
            candump: None,
        }
    }
}

const IDENTITY9: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// Where the start position comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum PositionSource {
    /// `alignment.position_m` in G.
    #[default]
    Configured,
    /// The mean of the GNSS fixes during the static period.
    Gnss,
    /// The spheres seen during the static period, identified by the tags heard.
    Target,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlignmentConfig {
    /// Length of the static period used for levelling and gyrocompassing, s.
    pub static_duration_s: f64,
    pub position_source: PositionSource,
    /// Start position of I in G, m (with `position_source = "configured"`).
    pub position_m: [f64; 3],
    /// 1σ of the start position, m.
    pub position_sigma_m: f64,
}

impl Default for AlignmentConfig {
    fn default() -> Self {
        Self {
            static_duration_s: 60.0,
            position_source: PositionSource::Configured,
            position_m: [0.0; 3],
            position_sigma_m: 0.01,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// Iterations of the iterated update at most (FAST-LIO `max_iteration`).
    pub max_iteration: u32,
    /// ZUPT: wheels still and |ω − ω̄| below this over the window, rad/s.
    pub zupt_gyro_threshold: f64,
    /// ZUPT: |f| − g and its spread below this over the window, m/s².
    pub zupt_accel_threshold: f64,
    /// ZUPT: length of the window the detector looks at, s.
    pub zupt_window_s: f64,
    /// ZUPT: 1σ of the zero-velocity pseudo-measurement, m/s.
    pub zupt_sigma_mps: f64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            max_iteration: 4,
            zupt_gyro_threshold: 2e-3,
            zupt_accel_threshold: 0.05,
            zupt_window_s: 0.5,
            zupt_sigma_mps: 0.002,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssConfig {
    /// Antenna position in I, m.
    pub lever_arm_m: [f64; 3],
    /// Fixes with NavSatStatus below this are ignored (−1 none, 0 fix, 1 SBAS, 2 GBAS/RTK).
    pub min_status: i8,
    /// Serial device of the NMEA receiver (`minenav run`); none: no live GNSS.
    #[serde(skip_serializing)]
    pub device: Option<String>,
    /// Line rate of `device`, bit/s.
    #[serde(skip_serializing)]
    pub baud: u32,
    /// `[gnss.nmea]`: which sentence closes an epoch, the clock model.
    #[serde(skip_serializing)]
    pub nmea: minenav_drivers::gnss::GnssConfig,
}

impl Default for GnssConfig {
    fn default() -> Self {
        Self {
            lever_arm_m: [0.0; 3],
            min_status: 0,
            device: None,
            baud: 9600,
            nmea: Default::default(),
        }
    }
}

/// `[uwb]`: the receiver of the targets' tag broadcasts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UwbConfig {
    /// Serial device; none: no live UWB.
    pub device: Option<String>,
    pub baud: u32,
    /// "tag-line" (the tag line protocol, drivers/src/uwb/README.md) or "dwm1001" (a
    /// DWM1001 tag polled with `dwm_loc_get`; the anchors it ranges to are the targets whose
    /// `[[target]] id` is the anchor's address).
    pub protocol: String,
    /// DWM1001: `dwm_loc_get` requests per second.
    pub rate_hz: f64,
    /// DWM1001: a request unanswered for this long is counted as a gap, ms.
    pub response_timeout_ms: u64,
}

/// The `[uwb] protocol`s `minenav run` knows.
pub const UWB_PROTOCOLS: [&str; 2] = ["tag-line", "dwm1001"];

impl Default for UwbConfig {
    fn default() -> Self {
        Self {
            device: None,
            baud: 115_200,
            protocol: "tag-line".into(),
            rate_hz: 10.0,
            response_timeout_ms: 100,
        }
    }
}

/// `[daemon]`: `minenav run`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaemonConfig {
    /// iceoryx2 services are `<prefix>/pose` and `<prefix>/health`.
    pub service_prefix: String,
    /// The iceoryx2 config file both the daemon and its consumers use (its `root-path` is
    /// where the service registry lives); none: iceoryx2's own lookup (`config/iceoryx2.toml`,
    /// the user's, `/etc/iceoryx2/iceoryx2.toml`, else built-in defaults under /tmp).
    pub iceoryx2_config: Option<std::path::PathBuf>,
    /// Where the navigation state is saved (1 Hz and on stop) and resumed from; none:
    /// `$STATE_DIRECTORY/nav-state.json` under systemd (`StateDirectory=`), else not saved.
    pub state_file: Option<std::path::PathBuf>,
    /// A saved state older than this (host clock) is not resumed: the vehicle is aligned
    /// afresh, s. Default 30.
    pub resume_max_age_s: f64,
    /// Resuming: 1σ of the speed the vehicle may have gained or lost while the daemon was
    /// down, m/s (added to the velocity variance; × the outage to the position's). Default 1.
    pub resume_sigma_speed_mps: f64,
    /// Resuming: 1σ of the rate the vehicle may have turned at while down, rad/s (× the
    /// outage to the attitude's variance). Default 0.05.
    pub resume_sigma_rate_rad_s: f64,
}

impl Default for DaemonConfig {
    fn default() -> Self {
        Self {
            service_prefix: "minenav".into(),
            iceoryx2_config: None,
            state_file: None,
            resume_max_age_s: 30.0,
            resume_sigma_speed_mps: 1.0,
            resume_sigma_rate_rad_s: 0.05,
        }
    }
}

/// Ablation switches (the paper's Table 6); all on by default.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnableConfig {
    /// Compensate the Earth rate and Coriolis in the mechanization.
    pub earth_rate: bool,
    /// Wheel-encoder velocity updates.
    pub wheels: bool,
    /// Non-holonomic constraints with the wheel update.
    pub nonholonomic: bool,
    /// Zero-velocity updates while stopped.
    pub zupt: bool,
    pub lidar: bool,
    pub targets: bool,
    /// Loop closures in the backend (confirmed by targets).
    pub loops: bool,
    pub gnss: bool,
}

impl Default for EnableConfig {
    fn default() -> Self {
        Self {
            earth_rate: true,
            wheels: true,
            nonholonomic: true,
            zupt: true,
            lidar: true,
            targets: true,
            loops: true,
            gnss: true,
        }
    }
}

impl EnableConfig {
    /// The names `--disable` accepts, with the switch each turns off.
    pub const NAMES: [&'static str; 8] = [
        "earth-rate",
        "wheels",
        "nonholonomic",
        "zupt",
        "lidar",
        "targets",
        "loops",
        "gnss",
    ];

    /// Turns off the named part (`earth-rate`, `wheels`, …).
    pub fn disable(&mut self, name: &str) -> Result<()> {
        let flag = match name.trim() {
            "earth-rate" => &mut self.earth_rate,
            "wheels" => &mut self.wheels,
            "nonholonomic" => &mut self.nonholonomic,
            "zupt" => &mut self.zupt,
            "lidar" => &mut self.lidar,
            "targets" => &mut self.targets,
            "loops" => &mut self.loops,
            "gnss" => &mut self.gnss,
            other => bail!(
                "unknown part {other:?} to disable; allowed: {}",
                Self::NAMES.join(", ")
            ),
        };
        *flag = false;
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarConfig {
    /// Topic `/lidar/<name>/points`.
    pub name: String,
    /// `os1-128`, `os1-64`, `os1-32`, `hap`.
    pub model: String,
    #[serde(default = "default_lidar_rate")]
    pub rate_hz: f64,
    /// Translation of L in I (`T_I_L`), m.
    #[serde(rename = "extrinsic_T", default)]
    pub extrinsic_t: [f64; 3],
    /// Rotation of L in I (`R_I_L`), row-major.
    #[serde(rename = "extrinsic_R", default = "identity9")]
    pub extrinsic_r: [f64; 9],
    /// Local UDP address the sensor's packets come to, e.g. "0.0.0.0:7502" (`minenav run`);
    /// none: no live LiDAR.
    #[serde(default, skip_serializing)]
    pub address: Option<String>,
    /// The sensor's IP address: packets from any other sender are counted and dropped.
    #[serde(default, skip_serializing)]
    pub sensor_address: Option<String>,
    /// The sensor's metadata JSON (Ouster `get_metadata`).
    #[serde(default, skip_serializing)]
    pub metadata: Option<std::path::PathBuf>,
    /// Livox HAP: the UDP port its commands go to.
    #[serde(default = "default_command_port", skip_serializing)]
    pub command_port: u16,
}

fn default_command_port() -> u16 {
    minenav_drivers::livox::control::HAP_CMD_PORT
}

fn default_lidar_rate() -> f64 {
    10.0
}
fn identity9() -> [f64; 9] {
    IDENTITY9
}

/// A spherical target's surveyed centre (what its UWB tag broadcasts).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSurvey {
    pub id: u32,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
    #[serde(default = "default_target_radius")]
    pub radius_m: f64,
}

fn default_target_radius() -> f64 {
    0.15
}

pub const LIDAR_MODELS: [&str; 4] = ["os1-128", "os1-64", "os1-32", "hap"];

/// A pose from `extrinsic_T` / `extrinsic_R` (row-major), checked to be a rotation.
pub fn extrinsic(t: &[f64; 3], r: &[f64; 9]) -> Result<Isometry3<f64>> {
    let m = Matrix3::from_row_slice(r);
    let err = (m.transpose() * m - Matrix3::identity()).abs().max();
    if err > 1e-6 || m.determinant() < 0.0 {
        bail!(
            "extrinsic_R is not a rotation (|RᵀR − I| = {err:.2e}, det = {:.3})",
            m.determinant()
        );
    }
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::from_column_slice(t)),
        UnitQuaternion::from_matrix(&m),
    ))
}

/// Row-major 9 numbers of a rotation.
pub fn rotation_row_major(q: &UnitQuaternion<f64>) -> [f64; 9] {
    let m = q.to_rotation_matrix().into_inner();
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 3 + c] = m[(r, c)];
        }
    }
    out
}

impl WheelConfig {
    /// `T_I_O`.
    pub fn t_i_o(&self) -> Result<Isometry3<f64>> {
        extrinsic(&self.extrinsic_t, &self.extrinsic_r)
    }
}

impl LidarConfig {
    /// `T_I_L`.
    pub fn t_i_l(&self) -> Result<Isometry3<f64>> {
        extrinsic(&self.extrinsic_t, &self.extrinsic_r)
    }
}

/// One key path segment for error reporting.
#[derive(Clone, Debug)]
enum Seg {
    Key(&'static str),
    Index(usize),
}

struct Problem {
    path: Vec<Seg>,
    message: String,
}

fn path_text(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates config text; `source` names it in errors.
    pub fn from_toml_str(text: &str, source: &str) -> Result<Config> {
        let config: Config = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| line_of_offset(text, s.start));
            let msg = e.message().to_string();
            // The line itself names the key (serde's message names only the type).
            match line {
                Some(l) => {
                    let at = text.lines().nth(l - 1).unwrap_or("").trim();
                    anyhow::anyhow!("{source}:{l}: {msg} (`{at}`)")
                }
                None => anyhow::anyhow!("{source}: {msg}"),
            }
        })?;
        let problems = config.problems();
        if !problems.is_empty() {
            let mut out = String::new();
            for p in &problems {
                let line = line_of_path(text, &p.path)
                    .map(|l| format!(":{l}"))
                    .unwrap_or_default();
                out.push_str(&format!(
                    "\n  {source}{line}: `{}`: {}",
                    path_text(&p.path),
                    p.message
                ));
            }
            bail!("invalid configuration:{out}");
        }
        Ok(config)
    }

    /// The config as TOML text (what the simulator writes to DIR/config.toml).
    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string_pretty(self).context("cannot serialise the configuration")
    }

    /// The geodetic origin of G.
    pub fn origin_geodetic(&self) -> crate::earth::Geodetic {
        crate::earth::Geodetic::from_degrees(
            self.origin.latitude_deg,
            self.origin.longitude_deg,
            self.origin.height_m,
        )
    }

    /// Checks ranges; an empty list means valid.
    fn problems(&self) -> Vec<Problem> {
        use Seg::*;
        let mut out = Vec::new();
        let mut check = |ok: bool, path: Vec<Seg>, allowed: String| {
            if !ok {
                out.push(Problem {
                    path,
                    message: allowed,
                });
            }
        };
        let o = &self.origin;
        check(
            (-90.0..=90.0).contains(&o.latitude_deg),
            vec![Key("origin"), Key("latitude_deg")],
            format!("{} is outside −90…90°", o.latitude_deg),
        );
        check(
            (-180.0..=180.0).contains(&o.longitude_deg),
            vec![Key("origin"), Key("longitude_deg")],
            format!("{} is outside −180…180°", o.longitude_deg),
        );
        check(
            (-12_000.0..=10_000.0).contains(&o.height_m),
            vec![Key("origin"), Key("height_m")],
            format!("{} m is outside −12 000…10 000 m", o.height_m),
        );
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let i = &self.imu;
        check(
            positive(i.rate_hz) && i.rate_hz <= 10_000.0,
            vec![Key("imu"), Key("rate_hz")],
            "must be in (0, 10000] Hz".into(),
        );
        for (k, v) in [
            ("gyroscope_noise_density", i.gyroscope_noise_density),
            ("gyroscope_random_walk", i.gyroscope_random_walk),
            ("accelerometer_noise_density", i.accelerometer_noise_density),
            ("accelerometer_random_walk", i.accelerometer_random_walk),
            ("gyroscope_bias", i.gyroscope_bias),
            ("accelerometer_bias", i.accelerometer_bias),
        ] {
            check(
                positive(v),
                vec![Key("imu"), Key(k)],
                "must be a positive number".into(),
            );
        }
        check(
            positive(i.max_gap_s),
            vec![Key("imu"), Key("max_gap_s")],
            "must be a positive number of seconds".into(),
        );
        let w = &self.wheel;
        for (k, v) in [
            ("rate_hz", w.rate_hz),
            ("pulses_per_revolution", w.pulses_per_revolution),
            ("radius_m", w.radius_m),
            ("track_width_m", w.track_width_m),
            ("speed_noise", w.speed_noise),
            ("nonholonomic_sigma_mps", w.nonholonomic_sigma_mps),
            ("scale_factor_sigma", w.scale_factor_sigma),
            ("gate_chi2", w.gate_chi2),
            ("gate_recovery_s", w.gate_recovery_s),
        ] {
            check(
                positive(v),
                vec![Key("wheel"), Key(k)],
                "must be a positive number".into(),
            );
        }
        check(
            non_negative(w.speed_noise_floor_mps),
            vec![Key("wheel"), Key("speed_noise_floor_mps")],
            "must be ≥ 0".into(),
        );
        check(
            non_negative(w.scale_factor_random_walk),
            vec![Key("wheel"), Key("scale_factor_random_walk")],
            "must be ≥ 0".into(),
        );
        if let Err(e) = w.t_i_o() {
            check(false, vec![Key("wheel"), Key("extrinsic_R")], e.to_string());
        }
        let a = &self.alignment;
        check(
            non_negative(a.static_duration_s) && a.static_duration_s <= 3600.0,
            vec![Key("alignment"), Key("static_duration_s")],
            "must be in [0, 3600] s".into(),
        );
        check(
            positive(a.position_sigma_m),
            vec![Key("alignment"), Key("position_sigma_m")],
            "must be a positive number".into(),
        );
        check(
            a.position_m.iter().all(|v| v.is_finite()),
            vec![Key("alignment"), Key("position_m")],
            "must be finite".into(),
        );
        let f = &self.filter;
        check(
            (1..=50).contains(&f.max_iteration),
            vec![Key("filter"), Key("max_iteration")],
            "must be in 1…50".into(),
        );
        for (k, v) in [
            ("zupt_gyro_threshold", f.zupt_gyro_threshold),
            ("zupt_accel_threshold", f.zupt_accel_threshold),
            ("zupt_window_s", f.zupt_window_s),
            ("zupt_sigma_mps", f.zupt_sigma_mps),
        ] {
            check(
                positive(v),
                vec![Key("filter"), Key(k)],
                "must be a positive number".into(),
            );
        }
        let td = &self.target_detection;
        for (k, v) in [
            ("cluster_distance_m", td.cluster_distance_m),
            ("range_sigma_m", td.range_sigma_m),
            ("radius_tolerance", td.radius_tolerance),
            ("max_range_m", td.max_range_m),
            ("association_gate_m", td.association_gate_m),
            ("min_detection_rate", td.min_detection_rate),
        ] {
            check(
                positive(v),
                vec![Key("target_detection"), Key(k)],
                "must be a positive number".into(),
            );
        }
        check(
            td.survey_sigma_m.is_finite() && td.survey_sigma_m >= 0.0,
            vec![Key("target_detection"), Key("survey_sigma_m")],
            "must be a number ≥ 0".into(),
        );
        check(
            td.min_detection_rate <= 1.0,
            vec![Key("target_detection"), Key("min_detection_rate")],
            "must be in (0, 1]".into(),
        );
        check(
            td.min_intensity.is_finite(),
            vec![Key("target_detection"), Key("min_intensity")],
            "must be a finite number".into(),
        );
        check(
            td.min_points >= 4,
            vec![Key("target_detection"), Key("min_points")],
            "must be at least 4 (a sphere centre has 3 unknowns)".into(),
        );
        check(
            (-1..=2).contains(&self.gnss.min_status),
            vec![Key("gnss"), Key("min_status")],
            "must be −1, 0, 1 or 2".into(),
        );
        let m = &self.map;
        check(
            m.voxel_m.is_finite() && (0.01..=10.0).contains(&m.voxel_m),
            vec![Key("map"), Key("voxel_m")],
            format!("{} m is outside 0.01…10 m", m.voxel_m),
        );
        check(
            (64..=16_384).contains(&m.picture_px),
            vec![Key("map"), Key("picture_px")],
            format!("{} px is outside 64…16384 px", m.picture_px),
        );
        let lo = &self.lidar_odometry;
        for (k, v) in [
            ("max_range_m", lo.max_range_m),
            ("filter_size_surf", lo.filter_size_surf),
            ("filter_size_map", lo.filter_size_map),
            ("map_radius_m", lo.map_radius_m),
            ("max_neighbour_distance_m", lo.max_neighbour_distance_m),
            ("plane_threshold_m", lo.plane_threshold_m),
            ("point_noise_m", lo.point_noise_m),
            ("keyframe_distance_m", lo.keyframe_distance_m),
            ("keyframe_angle_deg", lo.keyframe_angle_deg),
            ("timeout_s", lo.timeout_s),
            ("nis_gate_per_row", lo.nis_gate_per_row),
            ("max_correction_m", lo.max_correction_m),
            ("max_correction_deg", lo.max_correction_deg),
            ("reseed_after_s", lo.reseed_after_s),
        ] {
            check(
                positive(v),
                vec![Key("lidar_odometry"), Key(k)],
                "must be a positive number".into(),
            );
        }
        for (k, v) in [
            ("blind_m", lo.blind_m),
            ("map_min_point_distance_m", lo.map_min_point_distance_m),
            ("degeneracy_threshold", lo.degeneracy_threshold),
            ("map_drift_deg_per_sqrt_m", lo.map_drift_deg_per_sqrt_m),
            ("map_drift_m_per_sqrt_m", lo.map_drift_m_per_sqrt_m),
            ("robust_kernel_k", lo.robust_kernel_k),
            ("confirm_s", lo.confirm_s),
        ] {
            check(
                non_negative(v),
                vec![Key("lidar_odometry"), Key(k)],
                "must be a number ≥ 0".into(),
            );
        }
        check(
            lo.blind_m < lo.max_range_m,
            vec![Key("lidar_odometry"), Key("blind_m")],
            "must be below max_range_m".into(),
        );
        check(
            (1..=crate::lidar::config::MAX_POINTS_PER_VOXEL).contains(&lo.map_points_per_voxel),
            vec![Key("lidar_odometry"), Key("map_points_per_voxel")],
            format!(
                "must be in 1…{}",
                crate::lidar::config::MAX_POINTS_PER_VOXEL
            ),
        );
        check(
            (3..=crate::lidar::config::MAX_PLANE_NEIGHBOURS).contains(&lo.plane_neighbours),
            vec![Key("lidar_odometry"), Key("plane_neighbours")],
            format!(
                "must be in 3…{}",
                crate::lidar::config::MAX_PLANE_NEIGHBOURS
            ),
        );
        check(
            lo.threads <= 1024,
            vec![Key("lidar_odometry"), Key("threads")],
            "must be 0 (all cores) or a thread count up to 1024".into(),
        );
        for (k, v) in [
            ("body_box_min_m", lo.body_box_min_m),
            ("body_box_max_m", lo.body_box_max_m),
        ] {
            check(
                v.iter().all(|x| x.is_finite()),
                vec![Key("lidar_odometry"), Key(k)],
                "must be finite".into(),
            );
        }
        for (n, l) in self.lidars.iter().enumerate() {
            check(
                !l.name.is_empty()
                    && l.name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
                vec![Key("lidar"), Index(n), Key("name")],
                "must be a non-empty name of letters, digits, '_' or '-'".into(),
            );
            check(
                LIDAR_MODELS.contains(&l.model.as_str()),
                vec![Key("lidar"), Index(n), Key("model")],
                format!(
                    "unknown model {:?}; allowed: {}",
                    l.model,
                    LIDAR_MODELS.join(", ")
                ),
            );
            check(
                positive(l.rate_hz) && l.rate_hz <= 100.0,
                vec![Key("lidar"), Index(n), Key("rate_hz")],
                "must be in (0, 100] Hz".into(),
            );
            if let Err(e) = l.t_i_l() {
                check(
                    false,
                    vec![Key("lidar"), Index(n), Key("extrinsic_R")],
                    e.to_string(),
                );
            }
            if self.lidars[..n].iter().any(|o| o.name == l.name) {
                check(
                    false,
                    vec![Key("lidar"), Index(n), Key("name")],
                    format!("{:?} is used twice", l.name),
                );
            }
        }
        let u = &self.uwb;
        check(
            UWB_PROTOCOLS.contains(&u.protocol.as_str()),
            vec![Key("uwb"), Key("protocol")],
            format!(
                "unknown protocol {:?}; allowed: {}",
                u.protocol,
                UWB_PROTOCOLS.join(", ")
            ),
        );
        check(
            positive(u.rate_hz) && u.rate_hz <= 100.0,
            vec![Key("uwb"), Key("rate_hz")],
            "must be in (0, 100] requests per second".into(),
        );
        check(
            (1..=10_000).contains(&u.response_timeout_ms),
            vec![Key("uwb"), Key("response_timeout_ms")],
            "must be in 1…10000 ms".into(),
        );
        check(
            !(u.device.is_some() && u.protocol == "dwm1001" && self.targets.is_empty()),
            vec![Key("uwb"), Key("protocol")],
            "\"dwm1001\" needs [[target]] entries: the module reports which anchors it hears, \
             and an anchor is a target by its address = the target's id"
                .into(),
        );
        for (n, t) in self.targets.iter().enumerate() {
            check(
                (-90.0..=90.0).contains(&t.latitude_deg),
                vec![Key("target"), Index(n), Key("latitude_deg")],
                "outside −90…90°".into(),
            );
            check(
                (-180.0..=180.0).contains(&t.longitude_deg),
                vec![Key("target"), Index(n), Key("longitude_deg")],
                "outside −180…180°".into(),
            );
            check(
                t.height_m.is_finite(),
                vec![Key("target"), Index(n), Key("height_m")],
                "must be finite".into(),
            );
            check(
                positive(t.radius_m) && t.radius_m < 5.0,
                vec![Key("target"), Index(n), Key("radius_m")],
                "must be in (0, 5) m".into(),
            );
            if self.targets[..n].iter().any(|o| o.id == t.id) {
                check(
                    false,
                    vec![Key("target"), Index(n), Key("id")],
                    format!("target id {} is used twice", t.id),
                );
            }
        }
        let b = &self.backend;
        for (k, v) in [
            ("beacon_window_s", b.beacon_window_s),
            ("target_gate_chi2", b.target_gate_chi2),
            ("survey_mismatch_m", b.survey_mismatch_m),
            ("visit_gap_s", b.visit_gap_s),
            ("position_huber", b.position_huber),
            ("loop_voxel_m", b.loop_voxel_m),
            ("loop_point_sigma_m", b.loop_point_sigma_m),
            ("loop_max_rms_m", b.loop_max_rms_m),
            ("loop_max_correction_m", b.loop_max_correction_m),
            ("loop_max_correction_deg", b.loop_max_correction_deg),
            ("loop_effective_rows", b.loop_effective_rows),
            ("loop_huber", b.loop_huber),
            ("gnss_sigma_floor_m", b.gnss_sigma_floor_m),
            ("odometry_sigma_m_min", b.odometry_sigma_m_min),
            ("odometry_sigma_deg_min", b.odometry_sigma_deg_min),
        ] {
            check(
                positive(v),
                vec![Key("backend"), Key(k)],
                "must be a positive number".into(),
            );
        }
        for (k, v) in [
            ("odometry_sigma_m_per_sqrt_m", b.odometry_sigma_m_per_sqrt_m),
            (
                "odometry_sigma_deg_per_sqrt_m",
                b.odometry_sigma_deg_per_sqrt_m,
            ),
            ("sighting_sigma_floor_m", b.sighting_sigma_floor_m),
            ("target_gate_drift_fraction", b.target_gate_drift_fraction),
            ("loop_min_separation_s", b.loop_min_separation_s),
            ("geometric_loop_radius_m", b.geometric_loop_radius_m),
            ("geometric_loop_every_m", b.geometric_loop_every_m),
            ("geometric_loop_min_weakest", b.geometric_loop_min_weakest),
            ("gnss_min_interval_s", b.gnss_min_interval_s),
        ] {
            check(
                non_negative(v),
                vec![Key("backend"), Key(k)],
                "must be a number ≥ 0".into(),
            );
        }
        check(
            (0.0..=1.0).contains(&b.loop_min_inlier_fraction),
            vec![Key("backend"), Key("loop_min_inlier_fraction")],
            "must be in [0, 1]".into(),
        );
        check(
            (50..=1_000_000).contains(&b.loop_max_points),
            vec![Key("backend"), Key("loop_max_points")],
            "must be in 50…1000000".into(),
        );
        check(
            (1..=1000).contains(&b.loop_max_iterations),
            vec![Key("backend"), Key("loop_max_iterations")],
            "must be in 1…1000".into(),
        );
        check(
            b.loop_submap_keyframes <= 100,
            vec![Key("backend"), Key("loop_submap_keyframes")],
            "must be at most 100".into(),
        );
        out.extend(self.daemon_problems());
        for (k, message) in self.view.problems() {
            out.push(Problem {
                path: vec![Key("view"), Key(k)],
                message,
            });
        }
        for (k, message) in self.record.problems() {
            out.push(Problem {
                path: vec![Seg::Key("record"), Seg::Key(k)],
                message,
            });
        }
        for (k, message) in self.mode.problems() {
            out.push(Problem {
                path: vec![Seg::Key("mode"), Seg::Key(k)],
                message,
            });
        }
        if self.mode.localizes() && !(self.enable.lidar && !self.lidars.is_empty()) {
            out.push(Problem {
                path: vec![Seg::Key("mode"), Seg::Key("kind")],
                message: "\"localize\" tracks a saved LiDAR map: it needs a [[lidar]] and \
                          enable.lidar"
                    .into(),
            });
        }
        out
    }

    /// Whether the backend runs: enabled, and mapping (localizing adds nothing to the map).
    pub fn runs_backend(&self) -> bool {
        self.backend.enabled && !self.mode.localizes()
    }

    /// The daemon's cross-checks (issue 17): keys that parse but cannot work together.
    fn daemon_problems(&self) -> Vec<Problem> {
        use Seg::*;
        let mut out = Vec::new();
        let mut check = |ok: bool, path: Vec<Seg>, message: String| {
            if !ok {
                out.push(Problem { path, message });
            }
        };
        let d = &self.daemon;
        // iceoryx2 service names are at most 255 bytes; the longest is "<prefix>/health".
        check(
            !d.service_prefix.is_empty() && d.service_prefix.len() + "/health".len() <= 255,
            vec![Key("daemon"), Key("service_prefix")],
            format!(
                "must be 1…{} bytes (an iceoryx2 service name is at most 255), got {}",
                255 - "/health".len(),
                d.service_prefix.len()
            ),
        );
        for (k, v) in [
            ("resume_max_age_s", d.resume_max_age_s),
            ("resume_sigma_speed_mps", d.resume_sigma_speed_mps),
            ("resume_sigma_rate_rad_s", d.resume_sigma_rate_rad_s),
        ] {
            check(
                v.is_finite() && v >= 0.0,
                vec![Key("daemon"), Key(k)],
                "must be a non-negative number".into(),
            );
        }
        let i = &self.imu;
        if i.device.is_some() {
            // Both rates say how often a sample comes: the filter's noise discretisation and
            // gap checks use one, the KVH's delta-mode scaling and clock the other.
            check(
                (i.kvh.rate_hz - i.rate_hz).abs() <= 1e-6 * i.rate_hz,
                vec![Key("imu"), Key("kvh"), Key("rate_hz")],
                format!(
                    "{} Hz differs from `imu.rate_hz` = {} Hz: both are the unit's data rate (=DR)",
                    i.kvh.rate_hz, i.rate_hz
                ),
            );
        }
        for (k, dev, baud) in [
            ("imu", i.device.is_some(), i.baud),
            ("uwb", self.uwb.device.is_some(), self.uwb.baud),
            ("gnss", self.gnss.device.is_some(), self.gnss.baud),
        ] {
            check(
                !dev || baud > 0,
                vec![Key(k), Key("baud")],
                "must be a positive bit rate (e.g. 921600)".into(),
            );
        }
        let mut ports: Vec<(usize, std::net::SocketAddr)> = Vec::new();
        for (n, l) in self.lidars.iter().enumerate() {
            let Some(addr) = l.address.as_deref().and_then(|a| a.parse().ok()) else {
                continue;
            };
            let addr: std::net::SocketAddr = addr;
            if let Some((m, _)) = ports.iter().find(|(_, a)| {
                a.port() == addr.port()
                    && (a.ip() == addr.ip()
                        || a.ip().is_unspecified()
                        || addr.ip().is_unspecified())
            }) {
                check(
                    false,
                    vec![Key("lidar"), Index(n), Key("address")],
                    format!(
                        "{addr} is also the address of [[lidar]] #{}: two LiDARs cannot share a UDP \
                         port (the second bind fails, or steals the first's packets)",
                        m + 1
                    ),
                );
            }
            ports.push((n, addr));
        }
        // Health reports MAX_DRIVERS drivers: the IMU, wheels, UWB, GNSS, the LiDARs, and the
        // recorder.
        let drivers = 1
            + usize::from(self.record.enabled)
            + usize::from(self.wheel.can.is_some())
            + usize::from(self.uwb.device.is_some())
            + usize::from(self.gnss.device.is_some())
            + self.lidars.len();
        check(
            drivers <= crate::runtime::payload::MAX_DRIVERS,
            vec![Key("lidar")],
            format!(
                "{drivers} drivers configured, health reports at most {}",
                crate::runtime::payload::MAX_DRIVERS
            ),
        );
        out
    }
}

/// 1-based line of a byte offset.
pub fn line_of_offset(text: &str, offset: usize) -> usize {
    text.as_bytes()[..offset.min(text.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The line where the key at `path` is written, if it is written (else the nearest parent's).
fn line_of_path(text: &str, path: &[Seg]) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut table: &DeTable = root.get_ref();
    let mut best: Option<usize> = None;
    let mut i = 0;
    while i < path.len() {
        let Seg::Key(k) = path[i] else { return best };
        let (key, value) = table.iter().find(|(key, _)| key.get_ref().as_ref() == k)?;
        best = Some(line_of_offset(text, key.span().start));
        let mut v = value;
        if let Some(Seg::Index(n)) = path.get(i + 1) {
            let DeValue::Array(items) = v.get_ref() else {
                return best;
            };
            v = items.get(*n)?;
            best = Some(line_of_offset(text, v.span().start));
            i += 1;
        }
        match v.get_ref() {
            DeValue::Table(t) => table = t,
            _ => return best,
        }
        i += 1;
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str =
        "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n";

    #[test]
    fn minimal_config_gets_defaults() {
        let c = Config::from_toml_str(MINIMAL, "t.toml").unwrap();
        assert_eq!(c.imu, ImuConfig::default());
        assert!(c.enable.earth_rate);
        // 0.015 °/h in rad/s.
        assert!((c.imu.gyroscope_bias - 7.2722e-8).abs() < 1e-11);
    }

    #[test]
    fn roundtrip_through_toml() {
        let mut c = Config::from_toml_str(MINIMAL, "t").unwrap();
        c.lidars.push(LidarConfig {
            name: "front".into(),
            model: "os1-128".into(),
            rate_hz: 10.0,
            extrinsic_t: [1.0, 0.0, 0.5],
            extrinsic_r: IDENTITY9,
            address: None,
            sensor_address: None,
            metadata: None,
            command_port: 56000,
        });
        c.targets.push(TargetSurvey {
            id: 3,
            latitude_deg: 39.001,
            longitude_deg: 110.0,
            height_m: 1190.0,
            radius_m: 0.15,
        });
        let text = c.to_toml_string().unwrap();
        assert_eq!(Config::from_toml_str(&text, "t").unwrap(), c);
    }

    #[test]
    fn unknown_key_names_key_and_line() {
        let text = format!("{MINIMAL}[imu]\nrate_hz = 100.0\ngyro_noise = 1.0\n");
        let err = Config::from_toml_str(&text, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("c.toml:7") && err.contains("gyro_noise"),
            "{err}"
        );
    }

    #[test]
    fn wrong_type_names_line() {
        let text = format!("{MINIMAL}[wheel]\nradius_m = \"big\"\n");
        let err = Config::from_toml_str(&text, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("c.toml:6"), "{err}");
    }

    #[test]
    fn out_of_range_names_key_line_and_allowed() {
        let text = format!(
            "{MINIMAL}[wheel]\nrate_hz = 20.0\nradius_m = -0.4\n[[lidar]]\nname = \"front\"\nmodel = \"velodyne\"\n"
        );
        let err = Config::from_toml_str(&text, "c.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("c.toml:7: `wheel.radius_m`: must be a positive number"),
            "{err}"
        );
        assert!(
            err.contains("c.toml:10: `lidar[0].model`: unknown model \"velodyne\""),
            "{err}"
        );
    }

    #[test]
    fn disable_names() {
        let mut e = EnableConfig::default();
        e.disable("earth-rate").unwrap();
        e.disable("wheels").unwrap();
        assert!(!e.earth_rate && !e.wheels && e.zupt);
        assert!(
            e.disable("magic")
                .unwrap_err()
                .to_string()
                .contains("allowed")
        );
    }

    #[test]
    fn shipped_config_parses_and_documents_every_key() {
        let text = include_str!("../config.toml");
        let shipped = Config::from_toml_str(text, "config.toml").unwrap();
        // Every key the serialiser writes appears in the shipped file (commented or not).
        let mut full = shipped.clone();
        full.lidars.push(LidarConfig {
            name: "x".into(),
            model: "hap".into(),
            rate_hz: 10.0,
            extrinsic_t: [0.0; 3],
            extrinsic_r: IDENTITY9,
            address: None,
            sensor_address: None,
            metadata: None,
            command_port: 56000,
        });
        full.targets.push(TargetSurvey {
            id: 1,
            latitude_deg: 0.0,
            longitude_deg: 0.0,
            height_m: 0.0,
            radius_m: 0.15,
        });
        for line in full.to_toml_string().unwrap().lines() {
            if let Some((key, _)) = line.split_once(" = ") {
                assert!(
                    text.contains(&format!("{} =", key.trim())),
                    "config.toml does not document `{}`",
                    key.trim()
                );
            }
        }
        // Its values are the defaults.
        assert_eq!(shipped.imu, ImuConfig::default());
        assert_eq!(shipped.wheel, WheelConfig::default());
        assert_eq!(shipped.filter, FilterConfig::default());
        assert_eq!(shipped.alignment, AlignmentConfig::default());
    }
}
