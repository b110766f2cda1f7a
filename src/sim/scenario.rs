//! The scenario file (TOML, documented field by field in docs/scenario.md): where the mine is,
//! its geometry (`[network]`, the world's spec), the route, the sensors, the faults, the seed.
//!
//! Loading is raw parse (serde, `deny_unknown_fields`: the toml crate's errors carry the line)
//! then validation of ranges and of the route's feasibility; every validation error names the
//! TOML path of the field and, looked up in the source, its line.

use super::lidar::spec::LidarSpec;
use super::locate::locate;
use super::motion::Motion;
use super::route::Route;
use super::speed::{Constraint, Limits, SpeedProfile};
use super::world::World;
use super::world::spec::{NetworkSpec, SpecError};
use crate::earth::Geodetic;
use crate::sensors::TimeNs;
use anyhow::{Context, Result};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// g0 for µg, as in the brief (standard gravity).
pub const G0: f64 = 9.80665;
const DEG_PER_H: f64 = std::f64::consts::PI / 180.0 / 3600.0;

/// A field path and what is wrong with it (the line is added by [`Scenario::locate_error`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct FieldError {
    pub field: String,
    pub message: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// `[origin]`: the geodetic origin of G.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct OriginSpec {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above the WGS-84 ellipsoid, m.
    #[serde(default)]
    pub height_m: f64,
}

/// `[[route.stops]]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StopSpec {
    /// Index into `route.waypoints` (not the first or the last; the route must run straight
    /// through it).
    pub waypoint: usize,
    pub duration_s: f64,
}

/// `[route]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RouteSpec {
    /// Floor points `[e, n, u]` (m) under the axle centre O; O is `wheels.true_radius` above.
    pub waypoints: Vec<[f64; 3]>,
    /// Cruise speed (horizontal), m/s.
    #[serde(default = "d_speed")]
    pub speed_mps: f64,
    /// Largest yaw rate, rad/s: turns are driven at min(speed, max_yaw_rate · turn_radius).
    #[serde(default = "d_yaw_rate")]
    pub max_yaw_rate_radps: f64,
    /// Smallest radius of curvature of a turn, m.
    #[serde(default = "d_turn_radius")]
    pub turn_radius_m: f64,
    #[serde(default = "d_accel")]
    pub max_accel_mps2: f64,
    #[serde(default = "d_jerk")]
    pub max_jerk_mps3: f64,
    /// Length over which a change of grade is blended, m.
    #[serde(default = "d_grade_blend")]
    pub grade_blend_m: f64,
    /// Standing still at the start for alignment, s.
    #[serde(default = "d_static_start")]
    pub static_start_s: f64,
    /// Standing still at the end, s.
    #[serde(default = "d_end_still")]
    pub end_still_s: f64,
    #[serde(default)]
    pub stops: Vec<StopSpec>,
}

/// `[sensors.imu] grade`: which unit's figures the fields not given take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ImuGrade {
    /// The paper's Table 2 M-SINS.
    #[default]
    Paper,
    /// A tactical fibre-optic IMU: the KVH 1750's datasheet (docs/scenario.md says which
    /// datasheet figure feeds which field).
    Tactical,
}

impl ImuGrade {
    /// The grade's figures, in the units of [`ImuSpec`]; `rate_hz` is 100 for both (the KVH
    /// 1750 runs up to 1000 Hz; a scenario sets it).
    pub fn figures(self) -> ImuSpec {
        match self {
            ImuGrade::Paper => ImuSpec {
                grade: self,
                rate_hz: d_imu_rate(),
                gyro_bias_deg_per_h: 0.015,
                accel_bias_ug: 50.0,
                gyro_noise_deg_per_sqrt_h: 0.002,
                accel_noise_ug_per_sqrt_hz: 50.0,
                gyro_bias_walk_deg_per_h_per_sqrt_h: 0.001,
                accel_bias_walk_ug_per_sqrt_h: 5.0,
            },
            // KVH 1750: gyro bias instability <= 0.05 °/h and ARW <= 0.012 °/√h; accelerometer
            // bias instability <= 0.05 mg and VRW <= 0.12 mg/√Hz. The bias instability is the
            // residual bias of a run (the turn-on offset calibrated out) and also the walk's
            // size: the bias wanders by about that much per hour.
            ImuGrade::Tactical => ImuSpec {
                grade: self,
                rate_hz: d_imu_rate(),
                gyro_bias_deg_per_h: 0.05,
                accel_bias_ug: 50.0,
                gyro_noise_deg_per_sqrt_h: 0.012,
                accel_noise_ug_per_sqrt_hz: 120.0,
                gyro_bias_walk_deg_per_h_per_sqrt_h: 0.05,
                accel_bias_walk_ug_per_sqrt_h: 50.0,
            },
        }
    }
}

/// `[sensors.imu]` as written: `grade` picks the defaults, every figure given overrides it.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct ImuSpecFile {
    #[serde(default)]
    grade: ImuGrade,
    rate_hz: Option<f64>,
    gyro_bias_deg_per_h: Option<f64>,
    accel_bias_ug: Option<f64>,
    gyro_noise_deg_per_sqrt_h: Option<f64>,
    accel_noise_ug_per_sqrt_hz: Option<f64>,
    gyro_bias_walk_deg_per_h_per_sqrt_h: Option<f64>,
    accel_bias_walk_ug_per_sqrt_h: Option<f64>,
}

impl From<ImuSpecFile> for ImuSpec {
    fn from(f: ImuSpecFile) -> Self {
        let d = f.grade.figures();
        Self {
            grade: f.grade,
            rate_hz: f.rate_hz.unwrap_or(d.rate_hz),
            gyro_bias_deg_per_h: f.gyro_bias_deg_per_h.unwrap_or(d.gyro_bias_deg_per_h),
            accel_bias_ug: f.accel_bias_ug.unwrap_or(d.accel_bias_ug),
            gyro_noise_deg_per_sqrt_h: f
                .gyro_noise_deg_per_sqrt_h
                .unwrap_or(d.gyro_noise_deg_per_sqrt_h),
            accel_noise_ug_per_sqrt_hz: f
                .accel_noise_ug_per_sqrt_hz
                .unwrap_or(d.accel_noise_ug_per_sqrt_hz),
            gyro_bias_walk_deg_per_h_per_sqrt_h: f
                .gyro_bias_walk_deg_per_h_per_sqrt_h
                .unwrap_or(d.gyro_bias_walk_deg_per_h_per_sqrt_h),
            accel_bias_walk_ug_per_sqrt_h: f
                .accel_bias_walk_ug_per_sqrt_h
                .unwrap_or(d.accel_bias_walk_ug_per_sqrt_h),
        }
    }
}

/// `[sensors.imu]` resolved: units as in the paper's Table 2.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(from = "ImuSpecFile")]
pub struct ImuSpec {
    /// The grade the defaults came from.
    pub grade: ImuGrade,
    pub rate_hz: f64,
    /// 1σ of the constant gyro bias drawn per axis, °/h.
    pub gyro_bias_deg_per_h: f64,
    /// 1σ of the constant accelerometer bias drawn per axis, µg.
    pub accel_bias_ug: f64,
    /// Angle random walk (gyro white-noise density), °/√h.
    pub gyro_noise_deg_per_sqrt_h: f64,
    /// Velocity random walk (accelerometer white-noise density), µg/√Hz.
    pub accel_noise_ug_per_sqrt_hz: f64,
    /// Gyro bias random walk, °/h/√h.
    pub gyro_bias_walk_deg_per_h_per_sqrt_h: f64,
    /// Accelerometer bias random walk, µg/√h.
    pub accel_bias_walk_ug_per_sqrt_h: f64,
}

impl Default for ImuSpec {
    fn default() -> Self {
        ImuGrade::default().figures()
    }
}

impl ImuSpec {
    /// Gyro bias σ, rad/s.
    pub fn gyro_bias(&self) -> f64 {
        self.gyro_bias_deg_per_h * DEG_PER_H
    }
    /// Accelerometer bias σ, m/s².
    pub fn accel_bias(&self) -> f64 {
        self.accel_bias_ug * 1e-6 * G0
    }
    /// Gyro white-noise density, rad/s/√Hz (°/√h → rad/√s).
    pub fn gyro_noise_density(&self) -> f64 {
        self.gyro_noise_deg_per_sqrt_h * std::f64::consts::PI / 180.0 / 60.0
    }
    /// Accelerometer white-noise density, m/s²/√Hz.
    pub fn accel_noise_density(&self) -> f64 {
        self.accel_noise_ug_per_sqrt_hz * 1e-6 * G0
    }
    /// Gyro bias random-walk density, rad/s/√s.
    pub fn gyro_bias_walk(&self) -> f64 {
        self.gyro_bias_walk_deg_per_h_per_sqrt_h * DEG_PER_H / 60.0
    }
    /// Accelerometer bias random-walk density, m/s²/√s.
    pub fn accel_bias_walk(&self) -> f64 {
        self.accel_bias_walk_ug_per_sqrt_h * 1e-6 * G0 / 60.0
    }
    /// Sample period, ns.
    pub fn period_ns(&self) -> TimeNs {
        (1e9 / self.rate_hz).round() as TimeNs
    }
}

/// A mounting: translation and roll/pitch/yaw (R = Rz(yaw) · Ry(pitch) · Rx(roll)).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct MountSpec {
    #[serde(default)]
    pub translation_m: [f64; 3],
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

impl MountSpec {
    pub fn isometry(&self) -> Isometry3<f64> {
        let [r, p, y] = self.rpy_deg;
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation_m)),
            UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians()),
        )
    }
}

/// `[sensors.wheels]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WheelSpec {
    #[serde(default = "d_wheel_rate")]
    pub rate_hz: f64,
    #[serde(default = "d_pulses")]
    pub pulses_per_rev: u32,
    /// What the configuration states, m.
    #[serde(default = "d_radius")]
    pub nominal_radius_m: f64,
    /// The real radius (tyre wear): default nominal × 1.004.
    #[serde(default)]
    pub true_radius_m: Option<f64>,
    #[serde(default = "d_track")]
    pub track_m: f64,
    /// 1σ multiplicative noise on each interval's distance (0.003 = 0.3 %).
    #[serde(default = "d_speed_noise")]
    pub speed_noise: f64,
    /// T_I_O: pose of the odometer (axle centre) in I.
    #[serde(default = "d_t_i_o")]
    pub t_i_o: MountSpec,
}

impl Default for WheelSpec {
    fn default() -> Self {
        Self {
            rate_hz: d_wheel_rate(),
            pulses_per_rev: d_pulses(),
            nominal_radius_m: d_radius(),
            true_radius_m: None,
            track_m: d_track(),
            speed_noise: d_speed_noise(),
            t_i_o: d_t_i_o(),
        }
    }
}

impl WheelSpec {
    pub fn true_radius(&self) -> f64 {
        self.true_radius_m.unwrap_or(self.nominal_radius_m * 1.004)
    }
    pub fn period_ns(&self) -> TimeNs {
        (1e9 / self.rate_hz).round() as TimeNs
    }
}

/// `[[sensors.uwb.tags]]`: what one target's tag broadcasts beyond the truth.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TagSpec {
    /// The target's id (`network.targets[].id`).
    pub id: u32,
    /// Survey error in ENU, m: the tag (and the survey in config.toml) holds centre + this.
    #[serde(default)]
    pub survey_error_m: [f64; 3],
}

/// `[sensors.uwb]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct UwbSpec {
    /// A tag is heard while its target's centre is within this distance of I, m.
    #[serde(default = "d_uwb_range")]
    pub range_m: f64,
    /// Broadcasts per second of each tag.
    #[serde(default = "d_uwb_rate")]
    pub rate_hz: f64,
    #[serde(default = "d_rssi_1m")]
    pub rssi_at_1m_dbm: f64,
    #[serde(default = "d_path_loss")]
    pub path_loss_exponent: f64,
    #[serde(default = "d_rssi_noise")]
    pub rssi_noise_db: f64,
    /// 1σ per axis of a random survey error drawn for each target (added to `tags` errors), m.
    #[serde(default)]
    pub survey_sigma_m: f64,
    #[serde(default)]
    pub tags: Vec<TagSpec>,
}

impl Default for UwbSpec {
    fn default() -> Self {
        Self {
            range_m: d_uwb_range(),
            rate_hz: d_uwb_rate(),
            rssi_at_1m_dbm: d_rssi_1m(),
            path_loss_exponent: d_path_loss(),
            rssi_noise_db: d_rssi_noise(),
            survey_sigma_m: 0.0,
            tags: Vec::new(),
        }
    }
}

/// `[sensors.gnss]`: fixes while the antenna is on the surface (inside `network.surface`, at or
/// above its ground height).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct GnssSpec {
    #[serde(default = "d_gnss_rate")]
    pub rate_hz: f64,
    /// 1σ horizontal noise, m.
    #[serde(default = "d_gnss_h")]
    pub sigma_horizontal_m: f64,
    /// 1σ vertical noise, m.
    #[serde(default = "d_gnss_v")]
    pub sigma_vertical_m: f64,
    /// Antenna position in I, m.
    #[serde(default)]
    pub lever_arm_m: [f64; 3],
    /// NavSatStatus: "fix", "sbas" or "rtk".
    #[serde(default = "d_gnss_status")]
    pub status: GnssStatus,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GnssStatus {
    Fix,
    Sbas,
    Rtk,
}

impl GnssStatus {
    pub fn code(self) -> i8 {
        match self {
            GnssStatus::Fix => 0,
            GnssStatus::Sbas => 1,
            GnssStatus::Rtk => 2,
        }
    }
}

/// `[sensors]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct SensorsSpec {
    #[serde(default)]
    pub imu: ImuSpec,
    #[serde(default)]
    pub wheels: WheelSpec,
    #[serde(default)]
    pub lidars: Vec<LidarSpec>,
    #[serde(default)]
    pub uwb: UwbSpec,
    /// Absent: no GNSS receiver.
    #[serde(default)]
    pub gnss: Option<GnssSpec>,
}

/// A time window, seconds since the scenario start (t = 0 is the first instant of the static
/// start).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub start_s: f64,
    pub duration_s: f64,
}

impl Window {
    pub fn contains(&self, t: f64) -> bool {
        t >= self.start_s && t < self.start_s + self.duration_s
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LidarDropoutFault {
    pub start_s: f64,
    pub duration_s: f64,
    /// Which LiDAR (name); absent: all.
    #[serde(default)]
    pub lidar: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WheelSide {
    Left,
    Right,
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WheelSlipFault {
    pub start_s: f64,
    pub duration_s: f64,
    pub wheel: WheelSide,
    /// Extra wheel rotation spread evenly over the window, revolutions (negative: the wheel
    /// turns less than the ground it covers, e.g. skidding).
    pub extra_rev: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DecoyFault {
    pub start_s: f64,
    pub duration_s: f64,
    /// Index into `network.decoys`: the decoy is visible only inside its windows.
    pub decoy: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WrongTagFault {
    /// Target id whose tag broadcasts a wrong position.
    pub id: u32,
    /// Added to what the tag broadcasts (ENU, m); the survey in config.toml is not changed.
    pub offset_m: [f64; 3],
    /// Default: from the start.
    #[serde(default)]
    pub start_s: f64,
    /// Default: to the end.
    #[serde(default)]
    pub duration_s: Option<f64>,
}

/// `[faults]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct FaultsSpec {
    #[serde(default)]
    pub lidar_dropout: Vec<LidarDropoutFault>,
    #[serde(default)]
    pub imu_gap: Vec<Window>,
    #[serde(default)]
    pub wheel_slip: Vec<WheelSlipFault>,
    #[serde(default)]
    pub decoy: Vec<DecoyFault>,
    #[serde(default)]
    pub wrong_tag: Vec<WrongTagFault>,
}

/// The whole scenario file.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioSpec {
    #[serde(default)]
    pub description: String,
    #[serde(default = "d_seed")]
    pub seed: u64,
    /// Offset date-time of t = 0, e.g. `2026-01-01T00:00:00Z`.
    #[serde(default)]
    pub start_time: Option<toml::value::Datetime>,
    pub origin: OriginSpec,
    pub network: NetworkSpec,
    pub route: RouteSpec,
    #[serde(default)]
    pub sensors: SensorsSpec,
    #[serde(default)]
    pub faults: FaultsSpec,
    /// Model mismatch (issue 20); absent: none.
    #[serde(
        default,
        skip_serializing_if = "crate::sim::reality::RealitySpec::is_off"
    )]
    pub reality: crate::sim::reality::RealitySpec,
}

/// A loaded, validated scenario and the text it came from (for error lines later on).
#[derive(Debug, Clone)]
pub struct Scenario {
    pub spec: ScenarioSpec,
    /// File path or `builtin:<name>`.
    pub source_name: String,
    source: String,
    start_ns: TimeNs,
}

/// The built-in scenarios, embedded so `minenav sim roadway-500m` works from any directory.
pub const BUILTINS: &[(&str, &str)] = &[
    (
        "roadway-500m",
        include_str!("../../scenarios/roadway-500m.toml"),
    ),
    (
        "parallel-roadways",
        include_str!("../../scenarios/parallel-roadways.toml"),
    ),
    (
        "short-corridor",
        include_str!("../../scenarios/short-corridor.toml"),
    ),
    (
        "stationary",
        include_str!("../../scenarios/stationary.toml"),
    ),
];

/// Days from 1970-01-01 to a civil date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

fn datetime_ns(dt: &toml::value::Datetime) -> Result<TimeNs, String> {
    let (Some(date), Some(time), Some(offset)) = (dt.date, dt.time, dt.offset) else {
        return Err(format!(
            "{dt} needs a date, a time and an offset (e.g. 2026-01-01T00:00:00Z)"
        ));
    };
    let offset_min = match offset {
        toml::value::Offset::Z => 0,
        toml::value::Offset::Custom { minutes } => minutes as i64,
    };
    let days = days_from_civil(date.year as i64, date.month as i64, date.day as i64);
    let secs = days * 86_400
        + time.hour as i64 * 3600
        + time.minute as i64 * 60
        + time.second.unwrap_or(0) as i64
        - offset_min * 60;
    if secs < 0 {
        return Err(format!("{dt} is before 1970"));
    }
    Ok(secs * 1_000_000_000 + time.nanosecond.unwrap_or(0) as i64)
}

/// Default t = 0: 2026-01-01T00:00:00Z.
const DEFAULT_START_NS: TimeNs = 1_767_225_600_000_000_000;

impl Scenario {
    /// Loads a built-in scenario by name, or a scenario file by path.
    pub fn load(name_or_path: &str) -> Result<Self> {
        if let Some((name, text)) = BUILTINS.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml(text, &format!("builtin:{name}"));
        }
        let path = Path::new(name_or_path);
        let text = std::fs::read_to_string(path).with_context(|| {
            let names: Vec<&str> = BUILTINS.iter().map(|(n, _)| *n).collect();
            format!(
                "cannot read scenario file {name_or_path} (built-in scenarios: {})",
                names.join(", ")
            )
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and validates scenario text; `source_name` appears in error messages.
    pub fn from_toml(text: &str, source_name: &str) -> Result<Self> {
        let spec: ScenarioSpec = toml::from_str(text)
            .map_err(|e| anyhow::anyhow!("scenario {source_name}: {}", e.to_string().trim_end()))?;
        let mut scenario = Self {
            spec,
            source_name: source_name.to_string(),
            source: text.to_string(),
            start_ns: 0,
        };
        let start = match &scenario.spec.start_time {
            Some(dt) => datetime_ns(dt)
                .map_err(|m| scenario.locate_error(&FieldError::new("start_time", m)))?,
            None => DEFAULT_START_NS,
        };
        scenario.start_ns = start;
        scenario.validate().map_err(|e| scenario.locate_error(&e))?;
        scenario.motion().map_err(|e| scenario.locate_error(&e))?;
        Ok(scenario)
    }

    /// Builds the ray-castable world and checks that the route stays in free space: O and I
    /// sampled every 0.25 m of the route (and every waypoint on the floor).
    pub fn build_world(&self, motion: &Motion) -> Result<World> {
        let world = World::build(&self.spec.network, self.spec.seed).map_err(|e| match e
            .downcast_ref::<SpecError>()
        {
            Some(se) => self.locate_error(&FieldError::new(se.field.clone(), se.message.clone())),
            None => e.context(format!("scenario {}: network", self.source_name)),
        })?;
        self.check_route(motion, &world)
            .map_err(|e| self.locate_error(&e))?;
        Ok(world)
    }

    fn check_route(&self, motion: &Motion, world: &World) -> Result<(), FieldError> {
        let waypoints = &self.spec.route.waypoints;
        for (i, w) in waypoints.iter().enumerate() {
            let field = format!("route.waypoints[{i}]");
            match world.floor_height(&Vector3::new(w[0], w[1], w[2] + 1.0)) {
                None => {
                    return Err(FieldError::new(
                        field,
                        format!(
                            "[{}, {}] is not above any roadway floor or surface",
                            w[0], w[1]
                        ),
                    ));
                }
                Some(z) if (z - w[2]).abs() > 0.05 => {
                    return Err(FieldError::new(
                        field,
                        format!(
                            "u = {} m but the floor there is at {z:.3} m (waypoints are floor points)",
                            w[2]
                        ),
                    ));
                }
                Some(_) => {}
            }
        }
        let route = motion.route();
        let stations = route.stations();
        let n = (route.length() / 0.25).ceil() as usize;
        for k in 0..=n {
            let sigma = route.length() * k as f64 / n.max(1) as f64;
            let o = route.eval(sigma).p;
            if !world.is_free(&o) {
                let seg = stations.partition_point(|&s| s < sigma).saturating_sub(1);
                return Err(FieldError::new(
                    format!("route.waypoints[{}]", seg + 1),
                    format!(
                        "the route from waypoint {seg} leaves the roadway at [{:.2}, {:.2}, {:.2}] ({sigma:.1} m along it): the axle centre is not in free space",
                        o.x, o.y, o.z
                    ),
                ));
            }
        }
        // The body frame I (the M-SINS) must be in free space too: a wrong T_I_O puts it in rock.
        let steps = (motion.duration_s() / 0.1).ceil() as usize;
        for k in 0..=steps {
            let t = motion.duration_s() * k as f64 / steps.max(1) as f64;
            let p = motion.state_at(t).p;
            if !world.is_free(&p) {
                return Err(FieldError::new(
                    "sensors.wheels.t_i_o",
                    format!(
                        "at t = {t:.1} s the body frame I is at [{:.2}, {:.2}, {:.2}], outside the roadway (check T_I_O)",
                        p.x, p.y, p.z
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Turns a field error into a message with the file, line and field.
    pub fn locate_error(&self, e: &FieldError) -> anyhow::Error {
        match locate(&self.source, &e.field) {
            Some((line, true)) => anyhow::anyhow!(
                "scenario {}, line {line}: {}: {}",
                self.source_name,
                e.field,
                e.message
            ),
            Some((line, false)) => anyhow::anyhow!(
                "scenario {}, line {line} (the table where {} takes its default): {}: {}",
                self.source_name,
                e.field,
                e.field,
                e.message
            ),
            None => anyhow::anyhow!("scenario {}: {}: {}", self.source_name, e.field, e.message),
        }
    }

    /// t = 0 of the scenario, ns since the Unix epoch.
    pub fn start_ns(&self) -> TimeNs {
        self.start_ns
    }

    pub fn origin(&self) -> Geodetic {
        let o = self.spec.origin;
        Geodetic::from_degrees(o.lat_deg, o.lon_deg, o.height_m)
    }

    /// T_I_O from the wheel section.
    pub fn t_i_o(&self) -> Isometry3<f64> {
        self.spec.sensors.wheels.t_i_o.isometry()
    }

    /// The route's waypoints as positions of O (floor point + true wheel radius up).
    pub fn odometer_waypoints(&self) -> Vec<Vector3<f64>> {
        let r = self.spec.sensors.wheels.true_radius();
        self.spec
            .route
            .waypoints
            .iter()
            .map(|w| Vector3::new(w[0], w[1], w[2] + r))
            .collect()
    }

    /// The truth motion: route + speed profile + lever arm.
    pub fn motion(&self) -> Result<Motion, FieldError> {
        let r = &self.spec.route;
        let route = Route::new(&self.odometer_waypoints(), r.turn_radius_m, r.grade_blend_m)
            .map_err(|e| FieldError::new(format!("route.waypoints[{}]", e.waypoint), e.message))?;
        let turn_speed = r.speed_mps.min(r.max_yaw_rate_radps * r.turn_radius_m);
        // Turns and stops in order along the route.
        let mut items: Vec<(f64, Option<usize>, Constraint)> = route
            .turns()
            .iter()
            .map(|&(_, s0, s1)| {
                (
                    s0,
                    None,
                    Constraint::Hold {
                        sigma0: s0,
                        sigma1: s1,
                        speed: turn_speed,
                    },
                )
            })
            .collect();
        for (k, stop) in r.stops.iter().enumerate() {
            let field = format!("route.stops[{k}].waypoint");
            if stop.waypoint == 0 || stop.waypoint + 1 >= r.waypoints.len() {
                return Err(FieldError::new(
                    field,
                    format!(
                        "{}: a stop must be at an inner waypoint (1..={}); use static_start_s / end_still_s for the ends",
                        stop.waypoint,
                        r.waypoints.len().saturating_sub(2)
                    ),
                ));
            }
            if route.turns().iter().any(|t| t.0 == stop.waypoint) {
                return Err(FieldError::new(
                    field,
                    format!(
                        "waypoint {} is a corner; stops must be where the route runs straight through a waypoint",
                        stop.waypoint
                    ),
                ));
            }
            let sigma = route.stations()[stop.waypoint];
            items.push((
                sigma,
                Some(k),
                Constraint::Stop {
                    sigma,
                    duration: stop.duration_s,
                },
            ));
        }
        items.sort_by(|a, b| a.0.total_cmp(&b.0));
        let constraints: Vec<Constraint> = items.iter().map(|i| i.2).collect();
        let limits = Limits {
            max_accel: r.max_accel_mps2,
            max_jerk: r.max_jerk_mps3,
        };
        let profile = SpeedProfile::plan(
            route.length(),
            r.speed_mps,
            r.static_start_s,
            r.end_still_s,
            &constraints,
            limits,
        )
        .map_err(|e| {
            let field = match items.get(e.constraint) {
                Some((_, Some(k), _)) => format!("route.stops[{k}]"),
                Some((sigma, None, _)) => {
                    let wp = route
                        .turns()
                        .iter()
                        .find(|t| t.1 == *sigma)
                        .map(|t| t.0)
                        .unwrap_or(0);
                    format!("route.waypoints[{wp}]")
                }
                None => format!("route.waypoints[{}]", r.waypoints.len() - 1),
            };
            FieldError::new(field, format!("the speed profile {}", e.message))
        })?;
        Ok(Motion::new(route, profile, &self.t_i_o(), self.start_ns))
    }

    /// Range checks that serde cannot do.
    fn validate(&self) -> Result<(), FieldError> {
        let s = &self.spec;
        let o = s.origin;
        check(
            o.lat_deg.abs() < 89.0,
            "origin.lat_deg",
            format!("{}: must be within ±89°", o.lat_deg),
        )?;
        check(
            o.lon_deg.abs() <= 180.0,
            "origin.lon_deg",
            format!("{}: must be within ±180°", o.lon_deg),
        )?;
        check(
            o.height_m.abs() < 10_000.0,
            "origin.height_m",
            "must be within ±10 km",
        )?;

        s.network
            .validate()
            .map_err(|e| FieldError::new(e.field, e.message))?;
        let names: Vec<&str> = s.sensors.lidars.iter().map(|l| l.name.as_str()).collect();
        s.reality.validate(&names)?;

        let r = &s.route;
        check(
            r.waypoints.len() >= 2,
            "route.waypoints",
            "needs at least two waypoints",
        )?;
        for (i, w) in r.waypoints.iter().enumerate() {
            check(
                w.iter().all(|v| v.is_finite() && v.abs() < 1e6),
                format!("route.waypoints[{i}]"),
                "coordinates must be finite and within ±1000 km",
            )?;
        }
        positive(r.speed_mps, 30.0, "route.speed_mps", "m/s")?;
        positive(
            r.max_yaw_rate_radps,
            5.0,
            "route.max_yaw_rate_radps",
            "rad/s",
        )?;
        positive(r.turn_radius_m, 1000.0, "route.turn_radius_m", "m")?;
        positive(r.max_accel_mps2, 10.0, "route.max_accel_mps2", "m/s²")?;
        positive(r.max_jerk_mps3, 100.0, "route.max_jerk_mps3", "m/s³")?;
        range(r.grade_blend_m, 0.0, 1000.0, "route.grade_blend_m", "m")?;
        range(r.static_start_s, 0.0, 3600.0, "route.static_start_s", "s")?;
        range(r.end_still_s, 0.0, 3600.0, "route.end_still_s", "s")?;
        for (k, stop) in r.stops.iter().enumerate() {
            positive(
                stop.duration_s,
                3600.0,
                &format!("route.stops[{k}].duration_s"),
                "s",
            )?;
        }

        let imu = &s.sensors.imu;
        check(
            [100.0, 125.0, 200.0, 250.0, 400.0, 500.0, 1000.0].contains(&imu.rate_hz),
            "sensors.imu.rate_hz",
            format!(
                "{} Hz: allowed 100, 125, 200, 250, 400, 500, 1000 (an integer number of ns per sample)",
                imu.rate_hz
            ),
        )?;
        range(
            imu.gyro_bias_deg_per_h,
            0.0,
            1000.0,
            "sensors.imu.gyro_bias_deg_per_h",
            "°/h",
        )?;
        range(
            imu.accel_bias_ug,
            0.0,
            1e5,
            "sensors.imu.accel_bias_ug",
            "µg",
        )?;
        range(
            imu.gyro_noise_deg_per_sqrt_h,
            0.0,
            100.0,
            "sensors.imu.gyro_noise_deg_per_sqrt_h",
            "°/√h",
        )?;
        range(
            imu.accel_noise_ug_per_sqrt_hz,
            0.0,
            1e5,
            "sensors.imu.accel_noise_ug_per_sqrt_hz",
            "µg/√Hz",
        )?;
        range(
            imu.gyro_bias_walk_deg_per_h_per_sqrt_h,
            0.0,
            100.0,
            "sensors.imu.gyro_bias_walk_deg_per_h_per_sqrt_h",
            "°/h/√h",
        )?;
        range(
            imu.accel_bias_walk_ug_per_sqrt_h,
            0.0,
            1e5,
            "sensors.imu.accel_bias_walk_ug_per_sqrt_h",
            "µg/√h",
        )?;

        let w = &s.sensors.wheels;
        check(
            [10.0, 20.0, 25.0, 50.0, 100.0].contains(&w.rate_hz),
            "sensors.wheels.rate_hz",
            format!("{} Hz: allowed 10, 20, 25, 50, 100", w.rate_hz),
        )?;
        check(
            (1..=1_000_000).contains(&w.pulses_per_rev),
            "sensors.wheels.pulses_per_rev",
            "must be 1..=1000000",
        )?;
        range(
            w.nominal_radius_m,
            0.05,
            2.0,
            "sensors.wheels.nominal_radius_m",
            "m",
        )?;
        if let Some(t) = w.true_radius_m {
            range(t, 0.05, 2.0, "sensors.wheels.true_radius_m", "m")?;
        }
        range(w.track_m, 0.2, 10.0, "sensors.wheels.track_m", "m")?;
        range(
            w.speed_noise,
            0.0,
            0.5,
            "sensors.wheels.speed_noise",
            "(fraction)",
        )?;

        let mut names = std::collections::HashSet::new();
        for (i, l) in s.sensors.lidars.iter().enumerate() {
            l.validate(&format!("sensors.lidars[{i}]"))
                .map_err(|e| FieldError::new(e.field, e.message))?;
            check(
                names.insert(l.name.clone()),
                format!("sensors.lidars[{i}].name"),
                format!("{:?} is used twice", l.name),
            )?;
        }

        let u = &s.sensors.uwb;
        positive(u.range_m, 1000.0, "sensors.uwb.range_m", "m")?;
        positive(u.rate_hz, 100.0, "sensors.uwb.rate_hz", "Hz")?;
        range(
            u.rssi_noise_db,
            0.0,
            30.0,
            "sensors.uwb.rssi_noise_db",
            "dB",
        )?;
        range(
            u.path_loss_exponent,
            1.0,
            6.0,
            "sensors.uwb.path_loss_exponent",
            "",
        )?;
        range(
            u.survey_sigma_m,
            0.0,
            10.0,
            "sensors.uwb.survey_sigma_m",
            "m",
        )?;
        let ids: Vec<u32> = s.network.targets.iter().map(|t| t.id).collect();
        for (k, tag) in u.tags.iter().enumerate() {
            check(
                ids.contains(&tag.id),
                format!("sensors.uwb.tags[{k}].id"),
                format!("{}: no target with this id in network.targets", tag.id),
            )?;
        }
        if let Some(g) = &s.sensors.gnss {
            positive(g.rate_hz, 100.0, "sensors.gnss.rate_hz", "Hz")?;
            range(
                g.sigma_horizontal_m,
                0.0,
                100.0,
                "sensors.gnss.sigma_horizontal_m",
                "m",
            )?;
            range(
                g.sigma_vertical_m,
                0.0,
                100.0,
                "sensors.gnss.sigma_vertical_m",
                "m",
            )?;
        }

        let f = &s.faults;
        for (k, d) in f.lidar_dropout.iter().enumerate() {
            window(
                d.start_s,
                d.duration_s,
                &format!("faults.lidar_dropout[{k}]"),
            )?;
            if let Some(name) = &d.lidar {
                check(
                    names.contains(name),
                    format!("faults.lidar_dropout[{k}].lidar"),
                    format!("{name:?}: no LiDAR of this name in sensors.lidars"),
                )?;
            }
        }
        for (k, g) in f.imu_gap.iter().enumerate() {
            window(g.start_s, g.duration_s, &format!("faults.imu_gap[{k}]"))?;
        }
        for (k, w) in f.wheel_slip.iter().enumerate() {
            window(w.start_s, w.duration_s, &format!("faults.wheel_slip[{k}]"))?;
            range(
                w.extra_rev,
                -1e4,
                1e4,
                &format!("faults.wheel_slip[{k}].extra_rev"),
                "rev",
            )?;
        }
        for (k, d) in f.decoy.iter().enumerate() {
            window(d.start_s, d.duration_s, &format!("faults.decoy[{k}]"))?;
            check(
                d.decoy < s.network.decoys.len(),
                format!("faults.decoy[{k}].decoy"),
                format!(
                    "{}: network.decoys has {} entries",
                    d.decoy,
                    s.network.decoys.len()
                ),
            )?;
        }
        for (k, t) in f.wrong_tag.iter().enumerate() {
            check(
                ids.contains(&t.id),
                format!("faults.wrong_tag[{k}].id"),
                format!("{}: no target with this id", t.id),
            )?;
            check(
                t.offset_m.iter().all(|v| v.is_finite()),
                format!("faults.wrong_tag[{k}].offset_m"),
                "must be finite",
            )?;
            window(
                t.start_s,
                t.duration_s.unwrap_or(1.0),
                &format!("faults.wrong_tag[{k}]"),
            )?;
        }
        Ok(())
    }
}

fn check(ok: bool, field: impl Into<String>, message: impl Into<String>) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(FieldError::new(field, message))
    }
}

fn range(v: f64, lo: f64, hi: f64, field: &str, unit: &str) -> Result<(), FieldError> {
    check(
        v.is_finite() && v >= lo && v <= hi,
        field,
        format!("{v}: allowed {lo}..={hi} {unit}"),
    )
}

fn positive(v: f64, hi: f64, field: &str, unit: &str) -> Result<(), FieldError> {
    check(
        v.is_finite() && v > 0.0 && v <= hi,
        field,
        format!("{v}: must be > 0 and <= {hi} {unit}"),
    )
}

fn window(start: f64, duration: f64, path: &str) -> Result<(), FieldError> {
    range(start, 0.0, 1e6, &format!("{path}.start_s"), "s")?;
    positive(duration, 1e6, &format!("{path}.duration_s"), "s")
}

fn d_speed() -> f64 {
    3.0
}
fn d_yaw_rate() -> f64 {
    0.5
}
fn d_turn_radius() -> f64 {
    4.0
}
fn d_accel() -> f64 {
    0.5
}
fn d_jerk() -> f64 {
    0.5
}
fn d_grade_blend() -> f64 {
    10.0
}
fn d_static_start() -> f64 {
    60.0
}
fn d_end_still() -> f64 {
    5.0
}
fn d_imu_rate() -> f64 {
    100.0
}
fn d_wheel_rate() -> f64 {
    20.0
}
fn d_pulses() -> u32 {
    2048
}
fn d_radius() -> f64 {
    0.35
}
fn d_track() -> f64 {
    1.6
}
fn d_speed_noise() -> f64 {
    0.003
}
fn d_t_i_o() -> MountSpec {
    MountSpec {
        translation_m: [0.0, 0.0, -0.5],
        rpy_deg: [0.0, 0.0, 0.0],
    }
}
fn d_uwb_range() -> f64 {
    20.0
}
fn d_uwb_rate() -> f64 {
    2.0
}
fn d_rssi_1m() -> f64 {
    -40.0
}
fn d_path_loss() -> f64 {
    2.0
}
fn d_rssi_noise() -> f64 {
    2.0
}
fn d_gnss_rate() -> f64 {
    5.0
}
fn d_gnss_h() -> f64 {
    0.02
}
fn d_gnss_v() -> f64 {
    0.04
}
fn d_gnss_status() -> GnssStatus {
    GnssStatus::Rtk
}
fn d_seed() -> u64 {
    1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load_and_are_feasible() {
        for (name, _) in BUILTINS {
            let sc = Scenario::load(name).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            let m = sc.motion().unwrap();
            eprintln!(
                "{name}: {:.1} m, {:.1} s",
                m.route().length(),
                m.duration_s()
            );
            assert!(m.duration_s() > sc.spec.route.static_start_s);
        }
    }

    #[test]
    fn imu_grade_picks_the_defaults_and_given_figures_override_it() {
        let text = |imu: &str| {
            BUILTINS
                .iter()
                .find(|(n, _)| *n == "stationary")
                .unwrap()
                .1
                .replace("[sensors.imu]\nrate_hz = 100.0\n", imu)
        };
        let load = |imu: &str| {
            Scenario::from_toml(&text(imu), "t")
                .unwrap()
                .spec
                .sensors
                .imu
        };
        assert_eq!(load("[sensors.imu]\n"), ImuGrade::Paper.figures());
        assert_eq!(
            load("[sensors.imu]\ngrade = \"paper\"\n"),
            ImuSpec::default()
        );
        let tactical = load("[sensors.imu]\ngrade = \"tactical\"\n");
        assert_eq!(tactical, ImuGrade::Tactical.figures());
        assert_ne!(tactical, ImuSpec::default());
        let mixed =
            load("[sensors.imu]\ngrade = \"tactical\"\nrate_hz = 1000.0\naccel_bias_ug = 1000.0\n");
        assert_eq!(
            mixed,
            ImuSpec {
                rate_hz: 1000.0,
                accel_bias_ug: 1000.0,
                ..ImuGrade::Tactical.figures()
            }
        );
    }

    #[test]
    fn start_time_converts_to_unix_ns() {
        let dt: toml::value::Datetime = "2026-01-01T00:00:00Z".parse().unwrap();
        assert_eq!(datetime_ns(&dt).unwrap(), DEFAULT_START_NS);
        let dt: toml::value::Datetime = "2000-03-01T01:00:00.5+01:00".parse().unwrap();
        assert_eq!(
            datetime_ns(&dt).unwrap(),
            951_868_800_000_000_000 + 500_000_000
        );
    }
}
