//! The daemon's use of the map store: at start, the saved map run through the backend again
//! (its graph, targets and correction back as they were), and each new input appended after
//! the backend took it.
//!
//! The map continues only when the navigation does: a start that resumes the saved navigation
//! state stays in the frame the keyframes were taken in. A start that aligns afresh has a new
//! `odom` frame, so the saved map is moved aside (`map.<unix s>`, kept, never removed) and a
//! new one begun. A map that cannot be read is moved aside too (`map.damaged.<unix s>`), said
//! so, and navigation goes on.

use super::{MapStore, Recovered};
use crate::backend::Backend;
use crate::runtime::backend::MapOdomCell;
use std::path::{Path, PathBuf};

/// The map's directory beside the state file (`$STATE_DIRECTORY/map`).
pub fn dir_beside(state_file: &Path) -> PathBuf {
    state_file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
        .join("map")
}

fn move_aside(dir: &Path, tag: &str) {
    let s = crate::runtime::estimator_thread::wall_ns() / 1_000_000_000;
    let to = dir.with_file_name(format!("map.{tag}{s}"));
    match std::fs::rename(dir, &to) {
        Ok(()) => tracing::warn!("map: {} moved to {}", dir.display(), to.display()),
        Err(e) => tracing::error!("map: cannot move {} aside: {e}", dir.display()),
    }
}

/// Opens the map in `dir` for `backend`, restoring what it holds when `resumed`; None (logged)
/// if no map can be kept, the backend then running without one.
pub fn open(
    dir: &Path,
    origin: [f64; 3],
    resumed: bool,
    backend: &mut Backend,
    cell: &MapOdomCell,
) -> Option<(MapStore, Recovered)> {
    if !resumed && dir.join("index.json").exists() {
        tracing::info!("map: the navigation starts afresh (a new frame): a new map is begun");
        move_aside(dir, "");
    }
    let (store, inputs, rec) = match MapStore::open(dir, origin) {
        Ok(x) => x,
        Err(e) => {
            tracing::error!("map: {e:#}; it is kept aside and a new map begun");
            move_aside(dir, "damaged.");
            match MapStore::open(dir, origin) {
                Ok(x) => x,
                Err(e) => {
                    tracing::error!("map: {e:#}; running without a saved map");
                    return None;
                }
            }
        }
    };
    let mut last = None;
    for i in &inputs {
        last = backend.handle(i).or(last);
    }
    if let Some(c) = last {
        cell.set(c);
    }
    if rec.records > 0 || rec.torn_bytes > 0 {
        tracing::info!(
            "map: {} keyframes ({} records) restored from {}; lost: {}",
            rec.keyframes,
            rec.records,
            dir.display(),
            if rec.torn_bytes > 0 {
                format!("the record being written ({} bytes, cut)", rec.torn_bytes)
            } else {
                "none on disk".to_string()
            }
        );
    }
    Some((store, rec))
}
