//! The map on disk (docs/formats.md "The map on disk"): the backend's inputs — keyframes (with
//! their points and spheres), tags heard, GNSS fixes — in the order the backend took them,
//! in append-only segments of checksummed records, in `<state directory>/map/`. The backend
//! is deterministic, so running it again on them gives back its graph, its keyframe poses and
//! its targets exactly: these records are the map.
//!
//! Crash safety: a record is `MNR1`, its payload's length (u32) and CRC-32 (u32), then the
//! payload; every append is followed by fdatasync, so a record is committed once `append`
//! returns. `index.json` lists the sealed segments with their lengths and the open one; it is
//! replaced atomically (temporary file, fsync, rename, fsync of the directory) whenever a
//! segment is sealed or opened. Opening after a crash reads the sealed segments (damage there
//! is an error: committed data is never silently dropped) and the open one up to its first
//! record that is cut or fails its checksum: that torn tail is counted, logged, and cut off
//! so the next append follows the last good record.

pub mod codec;
pub mod restore;
pub mod run_map;

use crate::backend::BackendInput;
use crate::sensors::TimeNs;
use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

pub const FORMAT: &str = "minenav-map";
pub const VERSION: u32 = 1;
const MAGIC: &[u8; 4] = b"MNR1";
const HEADER: usize = 12;
/// A segment is sealed and the next one opened past this size.
pub const SEGMENT_BYTES: u64 = 64 << 20;
/// A record longer than this is damage, not data (a keyframe is a few MB at most).
const MAX_RECORD: usize = 256 << 20;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
struct Index {
    format: String,
    version: u32,
    /// `[origin]` latitude, longitude (°), height (m): the frame the map is in.
    origin: [f64; 3],
    /// Sealed segments: file name and length in bytes.
    sealed: Vec<(String, u64)>,
    /// The segment appended to.
    open: String,
}

/// What opening found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Recovered {
    /// Records read back, of which keyframes.
    pub records: u64,
    pub keyframes: u64,
    /// Bytes of a torn tail dropped from the open segment (0: it ended cleanly).
    pub torn_bytes: u64,
}

pub struct MapStore {
    dir: PathBuf,
    index: Index,
    file: File,
    len: u64,
    buf: Vec<u8>,
    /// The newest input time in the store: inputs up to it are in the map already (a replayed
    /// log restarted before its end gives them again).
    newest: Option<TimeNs>,
    /// Appends that failed (logged).
    pub errors: u64,
}

fn time_of(i: &BackendInput) -> TimeNs {
    match i {
        BackendInput::Keyframe(k) => k.t,
        BackendInput::Beacon { t, .. } => *t,
        BackendInput::Gnss(g) => g.t,
    }
}

fn segment_name(n: usize) -> String {
    format!("seg-{n:06}.log")
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
}

/// Records of `bytes` in order: the payloads, and where the good ones end.
fn records(bytes: &[u8]) -> (Vec<&[u8]>, usize) {
    let (mut out, mut at) = (Vec::new(), 0);
    while bytes.len() - at >= HEADER {
        let h = &bytes[at..at + HEADER];
        let len = u32::from_le_bytes(h[4..8].try_into().expect("4")) as usize;
        let crc = u32::from_le_bytes(h[8..12].try_into().expect("4"));
        if &h[..4] != MAGIC || len > MAX_RECORD || bytes.len() - at - HEADER < len {
            break;
        }
        let payload = &bytes[at + HEADER..at + HEADER + len];
        if crc32fast::hash(payload) != crc {
            break;
        }
        out.push(payload);
        at += HEADER + len;
    }
    (out, at)
}

impl MapStore {
    /// The inputs of the map in `dir` (of the frame `origin`), without writing anything (a
    /// map a running daemon appends to may be read): the inputs, and what was recovered.
    pub fn read(dir: &Path, origin: [f64; 3]) -> Result<(Vec<BackendInput>, Recovered)> {
        let (inputs, rec, _, _) = Self::read_all(dir, origin)?;
        Ok((inputs, rec))
    }

    fn read_all(
        dir: &Path,
        origin: [f64; 3],
    ) -> Result<(Vec<BackendInput>, Recovered, Index, usize)> {
        let index_path = dir.join("index.json");
        let index = match std::fs::read_to_string(&index_path) {
            Ok(text) => {
                let i: Index = serde_json::from_str(&text).with_context(|| {
                    format!("{}: not a minenav map index", index_path.display())
                })?;
                ensure!(
                    i.format == FORMAT && i.version == VERSION,
                    "{}: format {:?} version {}, this daemon reads {FORMAT:?} version {VERSION}",
                    index_path.display(),
                    i.format,
                    i.version
                );
                if i.origin
                    .iter()
                    .zip(origin)
                    .any(|(a, b)| (a - b).abs() > 1e-9)
                {
                    bail!(
                        "{}: a map of the origin {:?}, the config's is {origin:?}",
                        index_path.display(),
                        i.origin
                    );
                }
                i
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Index {
                format: FORMAT.into(),
                version: VERSION,
                origin,
                sealed: Vec::new(),
                open: segment_name(1),
            },
            Err(e) => return Err(e).with_context(|| format!("reading {}", index_path.display())),
        };
        let mut inputs = Vec::new();
        let mut rec = Recovered::default();
        let mut take = |payload: &[u8], name: &str| -> Result<()> {
            let input = codec::decode(payload)
                .with_context(|| format!("{}: record {}", dir.join(name).display(), rec.records))?;
            rec.records += 1;
            rec.keyframes += u64::from(matches!(input, BackendInput::Keyframe(_)));
            inputs.push(input);
            Ok(())
        };
        for (name, len) in &index.sealed {
            let path = dir.join(name);
            let bytes =
                std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
            let (payloads, good) = records(&bytes);
            ensure!(
                good as u64 == *len && bytes.len() as u64 == *len,
                "{}: sealed at {len} bytes, {} of its {} bytes are good records: the committed \
                 map is damaged",
                path.display(),
                good,
                bytes.len()
            );
            for p in payloads {
                take(p, name)?;
            }
        }
        let open_path = dir.join(&index.open);
        let bytes = match std::fs::read(&open_path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(e).with_context(|| format!("reading {}", open_path.display())),
        };
        let (payloads, good) = records(&bytes);
        for p in payloads {
            take(p, &index.open)?;
        }
        rec.torn_bytes = (bytes.len() - good) as u64;
        Ok((inputs, rec, index, good))
    }

    /// Opens the map in `dir` (created if absent) for the frame `origin`; returns the store,
    /// the inputs it holds in order, and what was recovered. A torn tail is cut off here.
    pub fn open(dir: &Path, origin: [f64; 3]) -> Result<(Self, Vec<BackendInput>, Recovered)> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let (inputs, rec, index, good) = Self::read_all(dir, origin)?;
        let open_path = dir.join(&index.open);
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&open_path)
            .with_context(|| format!("cannot open {}", open_path.display()))?;
        if rec.torn_bytes > 0 {
            tracing::warn!(
                "map: {}: {} bytes after its last good record (a write cut short) dropped",
                open_path.display(),
                rec.torn_bytes
            );
            file.set_len(good as u64)
                .and_then(|()| file.sync_all())
                .with_context(|| format!("cannot cut {}", open_path.display()))?;
        }
        let store = Self {
            dir: dir.to_path_buf(),
            index,
            file,
            len: good as u64,
            buf: Vec::new(),
            newest: inputs.iter().map(time_of).max(),
            errors: 0,
        };
        store.write_index()?;
        Ok((store, inputs, rec))
    }

    fn write_index(&self) -> Result<()> {
        let path = self.dir.join("index.json");
        let tmp = self.dir.join("index.json.tmp");
        let text = serde_json::to_string_pretty(&self.index)? + "\n";
        let write = || -> std::io::Result<()> {
            let mut f = File::create(&tmp)?;
            f.write_all(text.as_bytes())?;
            f.sync_all()?;
            std::fs::rename(&tmp, &path)?;
            sync_dir(&self.dir)
        };
        write().with_context(|| format!("cannot write {}", path.display()))
    }

    /// Appends `input` and syncs it: committed when this returns Ok. A failed append leaves
    /// at most a torn tail, which the next open drops.
    pub fn append(&mut self, input: &BackendInput) -> Result<()> {
        if self.len >= SEGMENT_BYTES {
            self.seal()?;
        }
        self.buf.clear();
        self.buf.extend_from_slice(&[0; HEADER]);
        codec::encode(input, &mut self.buf);
        let len = self.buf.len() - HEADER;
        let crc = crc32fast::hash(&self.buf[HEADER..]);
        self.buf[..4].copy_from_slice(MAGIC);
        self.buf[4..8].copy_from_slice(&(len as u32).to_le_bytes());
        self.buf[8..12].copy_from_slice(&crc.to_le_bytes());
        let path = self.dir.join(&self.index.open);
        self.file
            .write_all(&self.buf)
            .and_then(|()| self.file.sync_data())
            .with_context(|| format!("cannot append to {}", path.display()))?;
        self.len += self.buf.len() as u64;
        Ok(())
    }

    /// Whether `input` is no newer than what the store holds (given again: not to be taken).
    pub fn holds(&self, input: &BackendInput) -> bool {
        self.newest.is_some_and(|t| time_of(input) <= t)
    }

    /// [`Self::append`], a failure logged and counted instead of returned: the backend goes
    /// on in memory.
    pub fn save(&mut self, input: &BackendInput) {
        if let Err(e) = self.append(input) {
            self.errors += 1;
            if self.errors.is_power_of_two() {
                tracing::error!("map: {e:#} ({} inputs not saved so far)", self.errors);
            }
        } else {
            self.newest = self.newest.max(Some(time_of(input)));
        }
    }

    /// The open segment becomes sealed at its length; the next one is opened.
    fn seal(&mut self) -> Result<()> {
        let n = self.index.sealed.len() + 2;
        let next = segment_name(n);
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join(&next))
            .with_context(|| format!("cannot create {}", self.dir.join(&next).display()))?;
        let open = std::mem::replace(&mut self.index.open, next);
        self.index.sealed.push((open, self.len));
        self.write_index()?;
        self.file = file;
        self.len = 0;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::Keyframe;
    use nalgebra::{Isometry3, Matrix3, Matrix6, Vector3};

    fn keyframe(t: i64, n: usize) -> BackendInput {
        BackendInput::Keyframe(Keyframe {
            t,
            t_odom_body: Isometry3::new(
                Vector3::new(t as f64, 2.0, 3.0),
                Vector3::new(0.1, 0.2, 0.3),
            ),
            covariance: Matrix6::identity() * 0.01,
            points: (0..n).map(|i| [i as f32, 1.0, 2.0]).collect(),
            intensities: (0..n).map(|i| i as f32).collect(),
            spheres: vec![Sighting {
                centre: Vector3::new(1.0, 2.0, 3.0),
                covariance: Matrix3::identity(),
                scans: 3,
            }],
        })
    }
    use crate::targets::start::Sighting;

    fn inputs() -> Vec<BackendInput> {
        let mut v = Vec::new();
        for k in 0..20 {
            v.push(keyframe(k, 50 + k as usize));
            v.push(BackendInput::Beacon {
                t: k,
                id: 7,
                position_g: Vector3::new(1.0, -2.0, 0.5),
            });
        }
        v.push(BackendInput::Gnss(crate::backend::GnssObservation {
            t: 99,
            antenna_odom: Vector3::new(1.0, 2.0, 3.0),
            position_g: Vector3::new(4.0, 5.0, 6.0),
            covariance_g: Matrix3::identity(),
        }));
        v
    }

    fn same(a: &[BackendInput], b: &[BackendInput]) -> bool {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| format!("{x:?}") == format!("{y:?}"))
    }

    const O: [f64; 3] = [39.0, 110.0, 1200.0];

    #[test]
    fn appended_inputs_come_back_and_a_torn_tail_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let all = inputs();
        let (mut s, got, _) = MapStore::open(dir.path(), O).unwrap();
        assert!(got.is_empty());
        for i in &all {
            s.append(i).unwrap();
        }
        drop(s);
        let (_, got, rec) = MapStore::open(dir.path(), O).unwrap();
        assert!(same(&got, &all));
        assert_eq!((rec.records, rec.keyframes, rec.torn_bytes), (41, 20, 0));
        // Cut the open segment anywhere: the records before the cut come back, the rest is
        // dropped, and appending goes on after the last good one.
        let seg = dir.path().join(segment_name(1));
        let bytes = std::fs::read(&seg).unwrap();
        let (_, ends) = {
            let mut ends = Vec::new();
            let (p, _) = records(&bytes);
            let mut at = 0;
            for r in &p {
                at += HEADER + r.len();
                ends.push(at);
            }
            (p.len(), ends)
        };
        let mut state = 12345u64;
        for _ in 0..30 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let cut = (state >> 33) as usize % bytes.len();
            std::fs::write(&seg, &bytes[..cut]).unwrap();
            let (mut s, got, rec) = MapStore::open(dir.path(), O).unwrap();
            let n = ends.iter().filter(|&&e| e <= cut).count();
            assert_eq!(got.len(), n, "cut at {cut}");
            assert!(same(&got, &all[..n]));
            assert_eq!(
                rec.torn_bytes as usize,
                cut - ends[..n].last().copied().unwrap_or(0)
            );
            s.append(&all[n]).unwrap();
            drop(s);
            let (_, got, rec) = MapStore::open(dir.path(), O).unwrap();
            assert!(same(&got, &all[..=n]));
            assert_eq!(rec.torn_bytes, 0);
        }
        // A flipped byte fails its checksum: the records before it come back.
        let mut bad = bytes.clone();
        bad[ends[5] + HEADER + 3] ^= 0x40;
        std::fs::write(&seg, &bad).unwrap();
        let (_, got, rec) = MapStore::open(dir.path(), O).unwrap();
        assert!(same(&got, &all[..6]));
        assert!(rec.torn_bytes > 0);
    }

    #[test]
    fn sealed_segments_are_kept_and_damage_to_them_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let (mut s, _, _) = MapStore::open(dir.path(), O).unwrap();
        let big = keyframe(1, 700_000); // ~11 MB: a few fill a segment
        for _ in 0..8 {
            s.append(&big).unwrap();
        }
        drop(s);
        let (_, got, _) = MapStore::open(dir.path(), O).unwrap();
        assert_eq!(got.len(), 8);
        let first = dir.path().join(segment_name(1));
        let mut b = std::fs::read(&first).unwrap();
        b[100] ^= 1;
        std::fs::write(&first, &b).unwrap();
        let err = MapStore::open(dir.path(), O).err().unwrap().to_string();
        assert!(err.contains("damaged"), "{err}");
        // Another origin's map is refused.
        let dir = tempfile::tempdir().unwrap();
        drop(MapStore::open(dir.path(), O).unwrap());
        assert!(MapStore::open(dir.path(), [39.0, 111.0, 1200.0]).is_err());
    }
}
