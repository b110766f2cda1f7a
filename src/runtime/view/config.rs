//! `[view]`: the live Foxglove view of `minenav run` (and `minenav replay --view`).

use serde::{Deserialize, Serialize};

/// `[view]` (config.toml documents every key).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewConfig {
    /// Serve the view from `minenav run`. Default false.
    pub enabled: bool,
    /// Address the WebSocket server listens on. Default 127.0.0.1 (this host only): opening it
    /// to the vehicle's network (e.g. 0.0.0.0) is the operator's choice.
    pub bind: String,
    /// TCP port (0: any free port, logged). Default 8765 (Foxglove's).
    pub port: u16,
    /// Poses (and transforms) sent per second, Hz (the pose at IMU rate is decimated). Default 50.
    pub pose_rate_hz: f64,
    /// Points at most of the current sweep sent (decimated by an even stride). Default 20000.
    pub sweep_points: usize,
    /// Local map sent this often, Hz. Default 0.5.
    pub map_rate_hz: f64,
    /// Points at most of the local map sent. Default 200000.
    pub map_points: usize,
    /// Events between the estimator thread and the view thread; a full queue drops the new
    /// event and counts it (the estimator never waits). Default 64.
    pub queue: usize,
}

impl Default for ViewConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            bind: "127.0.0.1".into(),
            port: 8765,
            pose_rate_hz: 50.0,
            sweep_points: 20_000,
            map_rate_hz: 0.5,
            map_points: 200_000,
            queue: 64,
        }
    }
}

impl ViewConfig {
    /// Range errors as (key, what is allowed); empty means valid.
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        let mut check = |ok: bool, key: &'static str, allowed: &str| {
            if !ok {
                out.push((key, allowed.to_string()));
            }
        };
        check(
            self.bind.parse::<std::net::IpAddr>().is_ok(),
            "bind",
            "must be an IP address (127.0.0.1: this host only; 0.0.0.0: every interface)",
        );
        check(
            self.pose_rate_hz.is_finite() && self.pose_rate_hz > 0.0 && self.pose_rate_hz <= 1000.0,
            "pose_rate_hz",
            "must be in (0, 1000]",
        );
        check(
            self.map_rate_hz.is_finite() && self.map_rate_hz > 0.0 && self.map_rate_hz <= 10.0,
            "map_rate_hz",
            "must be in (0, 10]",
        );
        check(
            (1..=1_000_000).contains(&self.sweep_points),
            "sweep_points",
            "must be in 1…1000000",
        );
        check(
            (1..=5_000_000).contains(&self.map_points),
            "map_points",
            "must be in 1…5000000",
        );
        check(
            (4..=4096).contains(&self.queue),
            "queue",
            "must be in 4…4096",
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::ViewConfig;
    use crate::config::Config;

    const BASE: &str = "[origin]\nlatitude_deg = 39.0\nlongitude_deg = 110.0\nheight_m = 1200.0\n";

    #[test]
    fn the_shipped_config_documents_the_defaults() {
        let shipped = Config::from_toml_str(include_str!("../../../config.toml"), "config.toml");
        assert_eq!(shipped.unwrap().view, ViewConfig::default());
    }

    #[test]
    fn a_bad_view_key_or_value_names_it() {
        let err =
            Config::from_toml_str(&format!("{BASE}[view]\nbnd = \"0.0.0.0\"\n"), "t").unwrap_err();
        assert!(format!("{err:#}").contains("bnd"), "{err:#}");
        let err = Config::from_toml_str(
            &format!("{BASE}[view]\nbind = \"localhost\"\npose_rate_hz = 0.0\nqueue = 1\n"),
            "t",
        )
        .unwrap_err();
        let text = format!("{err:#}");
        for key in ["bind", "pose_rate_hz", "queue"] {
            assert!(text.contains(&format!("view.{key}")), "{key}: {text}");
        }
        // A type error names the line and its text (as for every section), here the port's.
        let err = Config::from_toml_str(&format!("{BASE}[view]\nport = 70000\n"), "t");
        let text = format!("{:#}", err.unwrap_err());
        assert!(
            text.contains("t:6") && text.contains("`port = 70000`"),
            "{text}"
        );
        let ok = Config::from_toml_str(&format!("{BASE}[view]\nenabled = true\nport = 0\n"), "t");
        assert!(ok.unwrap().view.enabled);
    }
}
