//! The navigation state saved across restarts (docs/formats.md, "nav-state.json"): written at
//! 1 Hz and on stop by a thread of its own (the estimator thread only drops a copy into a
//! slot, once per second), read once at start. One versioned JSON format, written atomically
//! (temporary file, fsync, rename, fsync of the directory), so a crash or a full disk leaves the
//! previous state or none, never half of one.
//!
//! A state is resumed only if it is of this format version, of the same `[origin]`, finite,
//! and younger than `daemon.resume_max_age_s` by the host clock; otherwise the daemon aligns
//! afresh and says why.

use crate::config::Config;
use crate::estimator::{RESUME_DIM, Resume};
use anyhow::{Context, Result, bail, ensure};
use nalgebra::{Matrix3, SMatrix, Vector3};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

pub const FORMAT: &str = "minenav-nav-state";
pub const VERSION: u32 = 1;
const FILE_NAME: &str = "nav-state.json";

#[derive(Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct StateFile {
    format: String,
    version: u32,
    /// Host wall time when written, ns since the Unix epoch (the age check).
    saved_unix_ns: i64,
    /// The daemon start that wrote it (`PosePayload::instance_id`).
    instance_id: u64,
    /// `[origin]` latitude, longitude (°), height (m): a state of another map is refused.
    origin: [f64; 3],
    /// IMU time of the state, ns since the Unix epoch.
    t_ns: i64,
    position_m: [f64; 3],
    /// R_G_I, row-major.
    rotation: [f64; 9],
    velocity_mps: [f64; 3],
    gyro_bias_rad_s: [f64; 3],
    accel_bias_m_s2: [f64; 3],
    wheel_scale: f64,
    /// Covariance of (δp, δθ, δv, δb_g, δb_a), 15×15 row-major.
    covariance: Vec<f64>,
}

/// The state file of a config: `daemon.state_file`, else `$STATE_DIRECTORY/nav-state.json`
/// (systemd's `StateDirectory=`; the first entry if it lists several), else none.
pub fn path(cfg: &Config) -> Option<PathBuf> {
    if let Some(p) = &cfg.daemon.state_file {
        return Some(p.clone());
    }
    let dirs = std::env::var_os("STATE_DIRECTORY")?;
    let first = dirs.to_str()?.split(':').next()?.to_string();
    (!first.is_empty()).then(|| Path::new(&first).join(FILE_NAME))
}

fn origin(cfg: &Config) -> [f64; 3] {
    let o = &cfg.origin;
    [o.latitude_deg, o.longitude_deg, o.height_m]
}

/// Writes `r` to `path` atomically.
pub fn write(path: &Path, cfg: &Config, r: &Resume, instance_id: u64) -> Result<()> {
    let file = StateFile {
        format: FORMAT.into(),
        version: VERSION,
        saved_unix_ns: super::estimator_thread::wall_ns(),
        instance_id,
        origin: origin(cfg),
        t_ns: r.t,
        position_m: r.p.into(),
        rotation: std::array::from_fn(|k| r.r[(k / 3, k % 3)]),
        velocity_mps: r.v.into(),
        gyro_bias_rad_s: r.b_g.into(),
        accel_bias_m_s2: r.b_a.into(),
        wheel_scale: r.scale,
        covariance: (0..RESUME_DIM * RESUME_DIM)
            .map(|k| r.cov[(k / RESUME_DIM, k % RESUME_DIM)])
            .collect(),
    };
    let text = serde_json::to_string_pretty(&file)?;
    let tmp = path.with_extension("json.tmp");
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(text.as_bytes())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::File::open(dir)?.sync_all()?;
        }
        Ok(())
    };
    write().with_context(|| format!("saving the navigation state to {}", path.display()))
}

/// The state in `path`, if there is one to resume: `Ok(None)` when there is no file or it is
/// too old; an error (the caller logs it and aligns) when it is unreadable or not ours.
pub fn read(path: &Path, cfg: &Config) -> Result<Option<Resume>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let f: StateFile = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a minenav navigation state", path.display()))?;
    ensure!(
        f.format == FORMAT && f.version == VERSION,
        "{}: format {:?} version {}, this daemon reads {FORMAT:?} version {VERSION}",
        path.display(),
        f.format,
        f.version
    );
    let o = origin(cfg);
    if f.origin.iter().zip(o).any(|(a, b)| (a - b).abs() > 1e-9) {
        bail!(
            "{}: saved for the origin {:?}, the config's is {o:?}",
            path.display(),
            f.origin
        );
    }
    ensure!(
        f.covariance.len() == RESUME_DIM * RESUME_DIM,
        "{}: covariance has {} entries, not {}",
        path.display(),
        f.covariance.len(),
        RESUME_DIM * RESUME_DIM
    );
    let numbers = f
        .position_m
        .iter()
        .chain(&f.rotation)
        .chain(&f.velocity_mps)
        .chain(&f.gyro_bias_rad_s)
        .chain(&f.accel_bias_m_s2)
        .chain(&f.covariance)
        .chain(std::iter::once(&f.wheel_scale));
    ensure!(
        numbers.into_iter().all(|v| v.is_finite()),
        "{}: a number is not finite",
        path.display()
    );
    let age_s = (super::estimator_thread::wall_ns() - f.saved_unix_ns) as f64 * 1e-9;
    if !(0.0..=cfg.daemon.resume_max_age_s).contains(&age_s) {
        tracing::info!(
            "{}: saved {age_s:.1} s ago, beyond daemon.resume_max_age_s = {} s: aligning afresh",
            path.display(),
            cfg.daemon.resume_max_age_s
        );
        return Ok(None);
    }
    let r = Matrix3::from_row_slice(&f.rotation);
    // A rotation that is not one (a hand-edited file) would poison the filter.
    ensure!(
        (r.transpose() * r - Matrix3::identity()).amax() < 1e-6 && r.determinant() > 0.0,
        "{}: `rotation` is not a rotation matrix",
        path.display()
    );
    Ok(Some(Resume {
        t: f.t_ns,
        p: Vector3::from(f.position_m),
        r,
        v: Vector3::from(f.velocity_mps),
        b_g: Vector3::from(f.gyro_bias_rad_s),
        b_a: Vector3::from(f.accel_bias_m_s2),
        scale: f.wheel_scale,
        cov: SMatrix::<f64, RESUME_DIM, RESUME_DIM>::from_row_slice(&f.covariance),
    }))
}

/// The estimator thread's end: the latest state, taken by the writer.
pub type Slot = Arc<Mutex<Option<Resume>>>;

/// The writer thread's body: every second, the newest state in `slot` to `path`, until
/// `stop`; a failure (full disk, read-only directory) is logged once per kind and retried.
pub fn writer(
    path: PathBuf,
    cfg: Config,
    slot: Slot,
    instance_id: u64,
    stop: Arc<std::sync::atomic::AtomicBool>,
) {
    let mut failing = false;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(200));
        let Some(r) = slot.lock().ok().and_then(|mut s| s.take()) else {
            continue;
        };
        match write(&path, &cfg, &r, instance_id) {
            Ok(()) if failing => {
                failing = false;
                tracing::info!("navigation state saved again to {}", path.display());
            }
            Ok(()) => {}
            Err(e) if !failing => {
                failing = true;
                tracing::warn!("{e:#}; retrying every second");
            }
            Err(_) => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(dir: &Path) -> Config {
        let mut c = Config::default();
        c.daemon.state_file = Some(dir.join("s.json"));
        c
    }

    fn state() -> Resume {
        Resume {
            t: 1_700_000_000_000_000_000,
            p: Vector3::new(12.5, -3.0, 0.25),
            r: *nalgebra::Rotation3::from_euler_angles(0.01, -0.02, 1.2).matrix(),
            v: Vector3::new(1.5, 0.1, 0.0),
            b_g: Vector3::new(1e-6, -2e-6, 3e-6),
            b_a: Vector3::new(1e-4, 2e-4, -3e-4),
            scale: 1.002,
            cov: SMatrix::<f64, RESUME_DIM, RESUME_DIM>::from_fn(|i, j| {
                if i == j { 1e-3 * (i + 1) as f64 } else { 1e-6 }
            }),
        }
    }

    #[test]
    fn a_saved_state_reads_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let c = cfg(dir.path());
        let p = path(&c).unwrap();
        write(&p, &c, &state(), 7).unwrap();
        let back = read(&p, &c).unwrap().expect("resumable");
        // serde_json's default parser is within an ulp or so, not bit-exact.
        let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-15);
        let s = state();
        assert_eq!((back.t, back.scale), (s.t, s.scale));
        for (a, b) in [
            (back.p.as_slice(), s.p.as_slice()),
            (back.r.as_slice(), s.r.as_slice()),
            (back.v.as_slice(), s.v.as_slice()),
            (back.b_g.as_slice(), s.b_g.as_slice()),
            (back.b_a.as_slice(), s.b_a.as_slice()),
            (back.cov.as_slice(), s.cov.as_slice()),
        ] {
            assert!(close(a, b), "{a:?} vs {b:?}");
        }
        assert!(
            !p.with_extension("json.tmp").exists(),
            "temporary file left"
        );
    }

    #[test]
    fn old_foreign_or_corrupt_states_are_not_resumed() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = cfg(dir.path());
        let p = path(&c).unwrap();
        assert_eq!(read(&p, &c).unwrap(), None, "no file");
        write(&p, &c, &state(), 7).unwrap();
        c.daemon.resume_max_age_s = 0.0;
        std::thread::sleep(std::time::Duration::from_millis(5));
        assert_eq!(read(&p, &c).unwrap(), None, "too old");
        c.daemon.resume_max_age_s = 30.0;
        c.origin.latitude_deg += 0.1;
        let e = read(&p, &c).unwrap_err();
        assert!(format!("{e:#}").contains("origin"), "{e:#}");
        c.origin.latitude_deg -= 0.1;
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, text.replace("\"version\": 1", "\"version\": 9")).unwrap();
        assert!(format!("{:#}", read(&p, &c).unwrap_err()).contains("version 9"));
        std::fs::write(&p, &text[..text.len() / 2]).unwrap();
        assert!(read(&p, &c).is_err(), "half a file");
    }
}
