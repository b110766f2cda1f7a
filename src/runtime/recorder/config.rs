//! `[record]`: the daemon's recording of its sensor inputs (docs/formats.md "Sensor log").

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Record every sensor input of `minenav run`. Default false.
    pub enabled: bool,
    /// Where the files go; none: `$STATE_DIRECTORY/recordings` under systemd.
    pub directory: Option<PathBuf>,
    /// A file is closed and the next one started at this size, MB (10⁶ bytes). Default 1000.
    pub max_file_mb: f64,
    /// … or when it spans this much measurement time, s. Default 600.
    pub max_file_s: f64,
    /// The recordings (`rec-*.mcap` in `directory`) never take more than this: the oldest file
    /// is removed first, MB. At least twice `max_file_mb`. Default 20000.
    pub disk_budget_mb: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            directory: None,
            max_file_mb: 1000.0,
            max_file_s: 600.0,
            disk_budget_mb: 20_000.0,
        }
    }
}

impl RecordConfig {
    /// Range errors as (key under `[record]`, what is allowed).
    pub fn problems(&self) -> Vec<(&'static str, String)> {
        let mut out = Vec::new();
        if !(self.max_file_mb.is_finite() && self.max_file_mb >= 0.01) {
            out.push(("max_file_mb", "must be at least 0.01 (10 kB)".to_string()));
        }
        if !(self.max_file_s.is_finite() && self.max_file_s >= 1.0) {
            out.push(("max_file_s", "must be at least 1 s".to_string()));
        }
        if !(self.disk_budget_mb.is_finite() && self.disk_budget_mb >= 2.0 * self.max_file_mb) {
            out.push((
                "disk_budget_mb",
                format!(
                    "must be at least twice `max_file_mb` ({} MB): the file being written and \
                     the newest closed one",
                    2.0 * self.max_file_mb
                ),
            ));
        }
        if self.enabled && self.directory.is_none() && std::env::var_os("STATE_DIRECTORY").is_none()
        {
            out.push((
                "directory",
                "is required with `enabled = true` outside systemd (no $STATE_DIRECTORY)"
                    .to_string(),
            ));
        }
        out
    }

    /// The directory the recordings go to: `directory`, else `$STATE_DIRECTORY/recordings`.
    pub fn dir(&self) -> Option<PathBuf> {
        if let Some(d) = &self.directory {
            return Some(d.clone());
        }
        let dirs = std::env::var_os("STATE_DIRECTORY")?;
        let first = dirs.to_str()?.split(':').next()?.to_string();
        (!first.is_empty()).then(|| Path::new(&first).join("recordings"))
    }

    pub fn max_file_bytes(&self) -> u64 {
        (self.max_file_mb * 1e6) as u64
    }

    pub fn budget_bytes(&self) -> u64 {
        (self.disk_budget_mb * 1e6) as u64
    }

    pub fn max_file_ns(&self) -> i64 {
        (self.max_file_s * 1e9) as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_documents_every_key_with_its_default() {
        let text = include_str!("../../../config.toml");
        let cfg = crate::config::Config::from_toml_str(text, "config.toml").unwrap();
        assert_eq!(cfg.record, RecordConfig::default());
        let full = RecordConfig {
            directory: Some("/x".into()),
            ..RecordConfig::default()
        };
        for line in toml::to_string(&full).unwrap().lines() {
            if let Some((key, _)) = line.split_once(" = ") {
                assert!(text.contains(&format!("{} =", key.trim())), "{key}");
            }
        }
    }

    #[test]
    fn ranges_name_the_key() {
        let bad = RecordConfig {
            max_file_mb: 100.0,
            disk_budget_mb: 150.0,
            max_file_s: 0.0,
            ..RecordConfig::default()
        };
        let keys: Vec<_> = bad.problems().into_iter().map(|p| p.0).collect();
        assert_eq!(keys, ["max_file_s", "disk_budget_mb"]);
    }
}
