//! Sensor clock → host clock.
//!
//! The estimator needs every measurement on one time axis, consistent to the millisecond
//! (docs/conventions.md: i64 ns since the Unix epoch). Two clocks are involved:
//!
//! * [`HostClock`]: the host's `CLOCK_MONOTONIC`, shifted once per process (the first
//!   `HostClock::new`) by (realtime − monotonic) so its values read as Unix-epoch ns. It never
//!   jumps (NTP steps do not move it), unlike the wall clock, and every driver shares it.
//! * The sensor's own clock (an IMU sample counter × nominal period, a LiDAR's packet timestamps,
//!   GNSS UTC). It is steady but has its own offset and rate error (tens of ppm).
//!
//! [`ClockMap`] learns `host_rx − sensor = c + d · (sensor − s_ref)` online, where `host_rx` is
//! when the bytes were read. That difference is the clock offset plus the transport latency; the
//! latency's jitter is averaged out by the fit, its mean is not visible to the fit and is taken
//! out with the configured `offset_ns` (set it to minus the known mean latency).
//!
//! The fit is an exponentially-forgetting least-squares line (weighted Welford form, so it stays
//! exact over days of samples), time constant `time_constant_s`. It is made robust to late
//! arrivals (a scheduler stall, a USB burst): a sample whose arrival is more than `late_gate_ns`
//! after the line is *late*: it is counted, left out of the fit, and stamped from the line
//! (its sensor time is still right). After `reset_after` consecutive samples outside the gate on
//! either side the line is wrong, not the samples (sensor rebooted, clock stepped), and the fit
//! restarts. A sample that arrives more than the gate *before* the line (the line is wrong, or
//! the latency fell) is stamped with its arrival: a measurement cannot postdate its own arrival.

use anyhow::{Context, Result, ensure};
use nix::time::{ClockId, clock_gettime};
use serde::Deserialize;

/// The host's monotonic clock, read as Unix-epoch ns.
#[derive(Clone, Copy, Debug)]
pub struct HostClock {
    /// realtime − monotonic, sampled once at construction.
    anchor_ns: i64,
}

fn read_ns(id: ClockId) -> Result<i64> {
    let ts = clock_gettime(id).with_context(|| format!("clock_gettime({id:?})"))?;
    Ok(ts.tv_sec() * 1_000_000_000 + ts.tv_nsec())
}

/// The one anchor of the process: taken by the first [`HostClock::new`], shared by every
/// later one, so all drivers (and a device reopened after an NTP step) read one time base.
static ANCHOR_NS: std::sync::OnceLock<i64> = std::sync::OnceLock::new();

impl HostClock {
    pub fn new() -> Result<Self> {
        if let Some(&anchor_ns) = ANCHOR_NS.get() {
            return Ok(Self { anchor_ns });
        }
        let mono = read_ns(ClockId::CLOCK_MONOTONIC)?;
        let real = read_ns(ClockId::CLOCK_REALTIME)?;
        Ok(Self {
            anchor_ns: *ANCHOR_NS.get_or_init(|| real - mono),
        })
    }

    /// Monotonic now, as Unix-epoch ns. `CLOCK_MONOTONIC` cannot fail on Linux once `new`
    /// succeeded; should it ever, the last resort is the anchor alone (never a panic).
    pub fn now_ns(&self) -> i64 {
        read_ns(ClockId::CLOCK_MONOTONIC).unwrap_or(0) + self.anchor_ns
    }
}

/// `[clock]` settings of one driver.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ClockConfig {
    /// Added to every mapped time, ns. Minus the mean transport latency (e.g. −1_000_000 for a
    /// serial line whose bytes arrive 1 ms after the sample). Default 0.
    pub offset_ns: i64,
    /// Estimate the sensor clock's rate error (drift). If false only the offset is fitted.
    pub estimate_drift: bool,
    /// Forgetting time constant of the fit, s. Default 30 s: long enough to average jitter,
    /// short enough to follow a crystal's thermal drift.
    pub time_constant_s: f64,
    /// An arrival more than this after the fitted line is "late", ns. Default 5 ms.
    pub late_gate_ns: i64,
    /// Consecutive samples outside the gate that restart the fit. Default 50.
    pub reset_after: u32,
    /// Samples before the drift estimate is trusted (the offset alone is used until then).
    pub min_samples: u32,
}

impl Default for ClockConfig {
    fn default() -> Self {
        Self {
            offset_ns: 0,
            estimate_drift: true,
            time_constant_s: 30.0,
            late_gate_ns: 5_000_000,
            reset_after: 50,
            min_samples: 20,
        }
    }
}

impl ClockConfig {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.time_constant_s.is_finite() && self.time_constant_s > 0.0,
            "clock.time_constant_s must be a positive number of seconds, got {}",
            self.time_constant_s
        );
        ensure!(
            self.late_gate_ns > 0,
            "clock.late_gate_ns must be > 0 ns, got {}",
            self.late_gate_ns
        );
        ensure!(self.reset_after > 0, "clock.reset_after must be ≥ 1");
        ensure!(self.min_samples >= 2, "clock.min_samples must be ≥ 2");
        Ok(())
    }
}

/// One mapped time stamp.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mapped {
    /// Measurement time on the host clock, ns.
    pub host_ns: i64,
    /// The arrival was later than the gate allows (count it in `Health::late`).
    pub late: bool,
}

/// Online fit of `host_rx − sensor` against sensor time. See the module docs.
#[derive(Clone, Debug)]
pub struct ClockMap {
    cfg: ClockConfig,
    /// Origins: x = (sensor − s0) s, y = (host_rx − sensor) − y0 ns; they keep the f64s small.
    s0: i64,
    y0: i64,
    started: bool,
    // Exponentially weighted Welford state.
    weight: f64,
    mean_x: f64,
    mean_y: f64,
    cxx: f64,
    cxy: f64,
    last_x: f64,
    n: u64,
    outside_in_a_row: u32,
    /// Last (sensor, mapped) pair, for the monotonic guard.
    last_sensor_ns: i64,
    last_mapped_ns: i64,
}

impl ClockMap {
    pub fn new(cfg: ClockConfig) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            s0: 0,
            y0: 0,
            started: false,
            weight: 0.0,
            mean_x: 0.0,
            mean_y: 0.0,
            cxx: 0.0,
            cxy: 0.0,
            last_x: 0.0,
            n: 0,
            outside_in_a_row: 0,
            last_sensor_ns: i64::MIN,
            last_mapped_ns: i64::MIN,
        })
    }

    /// A sensor without its own clock (CAN frames, a UART with no time field): the arrival time
    /// plus the configured offset.
    pub fn map_arrival(&self, host_rx_ns: i64) -> Mapped {
        Mapped {
            host_ns: host_rx_ns.saturating_add(self.cfg.offset_ns),
            late: false,
        }
    }

    /// Maps a sensor time, learning from its arrival time `host_rx_ns`.
    pub fn map(&mut self, sensor_ns: i64, host_rx_ns: i64) -> Mapped {
        let diff = host_rx_ns.saturating_sub(sensor_ns);
        if !self.started {
            self.restart(sensor_ns, diff);
        }
        let x = sensor_ns.saturating_sub(self.s0) as f64 * 1e-9;
        let y = diff.saturating_sub(self.y0) as f64;
        let residual = y - self.predict_y(x);
        let gate = self.cfg.late_gate_ns as f64;
        let late = residual > gate;
        if residual.abs() > gate && self.n > 0 {
            self.outside_in_a_row += 1;
            if self.outside_in_a_row >= self.cfg.reset_after {
                self.restart(sensor_ns, diff);
                self.absorb(0.0, 0.0);
                return self.finish(sensor_ns, host_rx_ns, 0.0, false);
            }
        } else {
            self.outside_in_a_row = 0;
            self.absorb(x, y);
        }
        let predicted = self.predict_y(x);
        self.finish(sensor_ns, host_rx_ns, predicted, late)
    }

    /// A recording replayed without its arrival times: the sensor clock is the only clock.
    /// The first sample is anchored at `host_rx_ns` (the replay's start), every later one
    /// follows the sensor clock exactly, so a replay keeps the sensor's own spacing.
    pub fn map_replay(&mut self, sensor_ns: i64, host_rx_ns: i64) -> Mapped {
        if !self.started {
            self.restart(sensor_ns, host_rx_ns.saturating_sub(sensor_ns));
        }
        Mapped {
            host_ns: sensor_ns
                .saturating_add(self.y0)
                .saturating_add(self.cfg.offset_ns),
            late: false,
        }
    }

    /// Current rate error of the sensor clock (host s per sensor s − 1), for health reports.
    pub fn drift(&self) -> f64 {
        self.slope_ns_per_s() * 1e-9
    }

    fn finish(&mut self, sensor_ns: i64, host_rx_ns: i64, predicted_y: f64, late: bool) -> Mapped {
        // Rounding a value of at most a few 1e9 to i64 is exact enough (sub-ns).
        let predicted_rx = sensor_ns
            .saturating_add(self.y0)
            .saturating_add(predicted_y.round() as i64);
        // Within the gate the line is the better estimate (it averages the jitter); beyond it on
        // the early side the arrival itself is the tighter bound.
        let causal = if host_rx_ns < predicted_rx.saturating_sub(self.cfg.late_gate_ns) {
            host_rx_ns
        } else {
            predicted_rx
        };
        let mut host_ns = causal.saturating_add(self.cfg.offset_ns);
        // While the line is young (few samples) or just restarted, its offset moves by more
        // than a sample period; the filter must still see time go forward with the sensor.
        if sensor_ns > self.last_sensor_ns && host_ns <= self.last_mapped_ns {
            host_ns = self.last_mapped_ns.saturating_add(1);
        }
        self.last_sensor_ns = sensor_ns;
        self.last_mapped_ns = host_ns;
        Mapped { host_ns, late }
    }

    fn restart(&mut self, sensor_ns: i64, diff: i64) {
        self.s0 = sensor_ns;
        self.y0 = diff;
        self.started = true;
        self.weight = 0.0;
        self.mean_x = 0.0;
        self.mean_y = 0.0;
        self.cxx = 0.0;
        self.cxy = 0.0;
        self.last_x = 0.0;
        self.n = 0;
        self.outside_in_a_row = 0;
    }

    fn absorb(&mut self, x: f64, y: f64) {
        // Sensor time going backwards (a replay restarted) must not grow the weights.
        let dt = (x - self.last_x).max(0.0);
        let keep = (-dt / self.cfg.time_constant_s).exp();
        self.last_x = self.last_x.max(x);
        self.weight = self.weight * keep + 1.0;
        let dx = x - self.mean_x;
        let dy = y - self.mean_y;
        self.mean_x += dx / self.weight;
        self.mean_y += dy / self.weight;
        self.cxx = self.cxx * keep + dx * (x - self.mean_x);
        self.cxy = self.cxy * keep + dx * (y - self.mean_y);
        self.n += 1;
    }

    fn slope_ns_per_s(&self) -> f64 {
        // Below ~1 ms² of spread in x the slope is noise (a burst of samples at one instant).
        if !self.cfg.estimate_drift
            || self.n < u64::from(self.cfg.min_samples)
            || self.cxx <= 1e-6 * self.weight
        {
            return 0.0;
        }
        self.cxy / self.cxx
    }

    fn predict_y(&self, x: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        self.mean_y + self.slope_ns_per_s() * (x - self.mean_x)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic xorshift so the test needs no RNG crate and never flakes.
    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn host_clock_is_epoch_and_monotonic() {
        let c = HostClock::new().expect("clocks readable");
        let a = c.now_ns();
        let b = c.now_ns();
        assert!(b >= a);
        // After 2020-01-01 and before 2100: it reads as Unix-epoch ns.
        assert!(
            a > 1_577_836_800_000_000_000 && a < 4_102_444_800_000_000_000,
            "{a}"
        );
    }

    #[test]
    fn every_host_clock_of_the_process_has_one_anchor() {
        let a = HostClock::new().expect("clocks readable");
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = HostClock::new().expect("clocks readable");
        assert_eq!(a.anchor_ns, b.anchor_ns);
    }

    /// A 200 Hz sensor whose crystal runs 80 ppm fast, 1 ms mean latency with 0..0.4 ms jitter,
    /// and one arrival in 50 delayed by 30 ms. After 10 s the stamps are within 0.1 ms of the
    /// true measurement times, the drift is found to 2 ppm, and every delayed arrival is late.
    #[test]
    fn learns_offset_and_drift_and_flags_late_arrivals() {
        let mut map = ClockMap::new(ClockConfig {
            offset_ns: -1_200_000,
            ..ClockConfig::default()
        })
        .expect("valid config");
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let t0_host: i64 = 1_700_000_000_000_000_000;
        let sensor0: i64 = 5_000_000_000;
        let mut late_expected = 0;
        let mut late_seen = 0;
        let mut worst_after_10s = 0i64;
        for k in 0..12_000i64 {
            let true_host = t0_host + k * 5_000_000;
            let sensor = sensor0 + ((k * 5_000_000) as f64 * (1.0 + 80e-6)).round() as i64;
            let mut latency = 1_000_000 + (rng.uniform() * 400_000.0) as i64;
            if k % 50 == 49 {
                latency += 30_000_000;
                late_expected += 1;
            }
            let m = map.map(sensor, true_host + latency);
            late_seen += i32::from(m.late);
            if k >= 2000 {
                worst_after_10s = worst_after_10s.max((m.host_ns - true_host).abs());
            }
        }
        assert_eq!(late_seen, late_expected);
        assert!(
            worst_after_10s < 100_000,
            "worst error {worst_after_10s} ns"
        );
        // host runs slow relative to the sensor: host_rx − sensor falls by 80 ppm of sensor time.
        let drift = map.drift();
        assert!(
            (drift + 80e-6 / (1.0 + 80e-6)).abs() < 2e-6,
            "drift {drift}"
        );
    }

    #[test]
    fn restarts_after_a_clock_step() {
        let mut map = ClockMap::new(ClockConfig::default()).expect("valid config");
        let host0: i64 = 1_000_000_000_000;
        for k in 0..500i64 {
            map.map(k * 10_000_000, host0 + k * 10_000_000);
        }
        // Sensor reboots: its clock starts at 0 again while the host goes on.
        let mut last = Mapped {
            host_ns: 0,
            late: false,
        };
        for k in 0..200i64 {
            last = map.map(k * 10_000_000, host0 + (500 + k) * 10_000_000);
        }
        assert_eq!(last.host_ns, host0 + 699 * 10_000_000);
        assert!(!last.late);
    }

    #[test]
    fn never_after_arrival_and_config_checked() {
        let mut map = ClockMap::new(ClockConfig::default()).expect("valid config");
        let m = map.map(0, 100);
        assert_eq!(m.host_ns, 100);
        for s in [i64::MIN, i64::MAX, 0, -1] {
            let _ = map.map(s, s.wrapping_neg());
        }
        let bad = ClockConfig {
            time_constant_s: f64::NAN,
            ..ClockConfig::default()
        };
        let err = ClockMap::new(bad).expect_err("NaN time constant rejected");
        assert!(err.to_string().contains("time_constant_s"));
    }
}
