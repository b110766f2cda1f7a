//! PLY, binary little-endian, through ply-rs-bw: `map.ply` (vertex: x y z in G as float, m;
//! intensity float; keyframe uint; time double, s since the epoch) and the kept keyframe clouds
//! `keyframes.ply` (vertex: x y z in I of its keyframe, float, m; intensity float; keyframe uint).

use crate::map::{GlobalMap, KeyframeCloud};
use crate::sensors::TimeNs;
use anyhow::{Context, Result, bail};
use ply_rs_bw::parser::Parser;
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, PropertyAccess, PropertyAccessResult, PropertyDef,
    PropertyType, ScalarType,
};
use ply_rs_bw::writer::Writer;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Default)]
struct Vertex {
    p: [f32; 3],
    intensity: f32,
    keyframe: u32,
    time: f64,
}

impl PropertyAccess for Vertex {
    fn new() -> Self {
        Self::default()
    }
    fn get_float(&self, name: &str) -> Option<f32> {
        match name {
            "x" => Some(self.p[0]),
            "y" => Some(self.p[1]),
            "z" => Some(self.p[2]),
            "intensity" => Some(self.intensity),
            _ => None,
        }
    }
    fn get_uint(&self, name: &str) -> Option<u32> {
        (name == "keyframe").then_some(self.keyframe)
    }
    fn get_double(&self, name: &str) -> Option<f64> {
        (name == "time").then_some(self.time)
    }
    fn set_float(&mut self, name: &str, v: f32) -> PropertyAccessResult {
        match name {
            "x" => self.p[0] = v,
            "y" => self.p[1] = v,
            "z" => self.p[2] = v,
            "intensity" => self.intensity = v,
            _ => return PropertyAccessResult::Ignored,
        }
        PropertyAccessResult::Set
    }
    fn set_uint(&mut self, name: &str, v: u32) -> PropertyAccessResult {
        if name != "keyframe" {
            return PropertyAccessResult::Ignored;
        }
        self.keyframe = v;
        PropertyAccessResult::Set
    }
}

fn header(count: usize, with_time: bool, comment: &str) -> Header {
    let mut h = Header::new();
    h.encoding = Encoding::BinaryLittleEndian;
    h.comments.push(comment.into());
    let mut e = ElementDef::new("vertex".into());
    e.count = count;
    let mut add = |name: &str, t: ScalarType| {
        e.properties
            .add(PropertyDef::new(name.into(), PropertyType::Scalar(t)));
    };
    for n in ["x", "y", "z", "intensity"] {
        add(n, ScalarType::Float);
    }
    add("keyframe", ScalarType::UInt);
    if with_time {
        add("time", ScalarType::Double);
    }
    h.elements.add(e);
    h
}

fn write_all(
    path: &Path,
    header: &Header,
    vertices: impl Iterator<Item = Vertex>,
) -> Result<PathBuf> {
    let mut out = super::create(path)?;
    let w = Writer::<Vertex>::new();
    let def = &header.elements["vertex"];
    let io = |e: std::io::Error| anyhow::anyhow!("cannot write {}: {e}", path.display());
    w.write_header(&mut out, header).map_err(io)?;
    for v in vertices {
        w.write_little_endian_element(&mut out, &v, def)
            .map_err(io)?;
    }
    out.flush().map_err(io)?;
    Ok(path.to_path_buf())
}

/// `map.ply`: the map in G.
pub fn write_map(path: &Path, map: &GlobalMap) -> Result<PathBuf> {
    let h = header(
        map.points().len(),
        true,
        "minenav global map: x y z in G (ENU at the origin of map.json), m; time s since the epoch",
    );
    write_all(
        path,
        &h,
        map.points().iter().map(|q| Vertex {
            p: q.p,
            intensity: q.intensity,
            keyframe: q.keyframe,
            time: map.time_of(q) as f64 * 1e-9,
        }),
    )
}

/// `keyframes.ply`: each keyframe's points in its own I.
pub fn write_keyframes(path: &Path, keyframes: &[KeyframeCloud]) -> Result<()> {
    let n = keyframes.iter().map(KeyframeCloud::len).sum();
    let h = header(
        n,
        false,
        "minenav keyframe clouds: x y z in I of the keyframe (keyframe_poses.tum line k), m",
    );
    let vertices = keyframes.iter().enumerate().flat_map(|(id, k)| {
        (0..k.len()).map(move |i| {
            let p = k.point(i);
            Vertex {
                p: [p.x as f32, p.y as f32, p.z as f32],
                intensity: k.intensity(i),
                keyframe: id as u32,
                time: 0.0,
            }
        })
    });
    write_all(path, &h, vertices)?;
    Ok(())
}

/// Reads `keyframes.ply` back into one cloud per keyframe (`times[k]` = keyframe k's time).
pub fn read_keyframes(path: &Path, times: &[TimeNs]) -> Result<Vec<KeyframeCloud>> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut r = std::io::BufReader::with_capacity(1 << 20, file);
    let parser = Parser::<Vertex>::new();
    let header = parser
        .read_header(&mut ply_rs_bw::parser::Reader::new(&mut r))
        .map_err(|e| anyhow::anyhow!("{}: not a PLY header: {e}", path.display()))?;
    let Some(def) = header.elements.get("vertex") else {
        bail!("{}: no vertex element", path.display());
    };
    if header.encoding != Encoding::BinaryLittleEndian {
        bail!("{}: not binary little-endian", path.display());
    }
    let mut pts: Vec<Vec<[f32; 3]>> = vec![Vec::new(); times.len()];
    let mut ints: Vec<Vec<f32>> = vec![Vec::new(); times.len()];
    for i in 0..def.count {
        let v = parser
            .read_little_endian_element(&mut r, def)
            .map_err(|e| anyhow::anyhow!("{}: vertex {i}: {e}", path.display()))?;
        let k = v.keyframe as usize;
        if k >= times.len() {
            bail!(
                "{}: vertex {i} names keyframe {k}, but there are {}",
                path.display(),
                times.len()
            );
        }
        pts[k].push(v.p);
        ints[k].push(v.intensity);
    }
    Ok(times
        .iter()
        .zip(pts.iter().zip(&ints))
        .map(|(&t, (p, i))| KeyframeCloud::new(t, p, i).0)
        .collect())
}
