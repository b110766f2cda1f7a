//! g2o pose-graph files (docs/formats.md): `VERTEX_SE3:QUAT id x y z qx qy qz qw`,
//! `EDGE_SE3:QUAT i j x y z qx qy qz qw` + the upper triangle of the 6×6 information (row by row,
//! translation first), `FIX id`. Every bad line is an error naming the file and the line.

use crate::graph::{Factor, NodeId, Pose, PoseGraph};
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Matrix6, Quaternion, Translation3, UnitQuaternion};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

/// Quaternions in files carry ~7 decimals; a norm further than this from 1 is a corrupt line.
const QUATERNION_NORM_TOL: f64 = 1e-4;

/// A g2o file as a graph, plus what is needed to write it back with the file's vertex ids.
pub struct G2oGraph {
    pub graph: PoseGraph,
    /// File vertex id of each node, in node order (= the file's vertex order).
    pub vertex_ids: Vec<i64>,
    /// The edges as read (node indices), in file order.
    pub edges: Vec<G2oEdge>,
}

/// One `EDGE_SE3:QUAT`.
#[derive(Clone, Debug, PartialEq)]
pub struct G2oEdge {
    pub from: NodeId,
    pub to: NodeId,
    pub t_from_to: Pose,
    pub information: Matrix6<f64>,
}

/// What to do with an edge whose information matrix is not positive definite (some public
/// benchmarks carry such edges).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Repair {
    /// Refuse the file, naming the line.
    #[default]
    Refuse,
    /// The nearest symmetric positive-definite matrix in the Frobenius norm: the eigenvalues
    /// floored at [`NEAREST_PD_FLOOR`] times the largest (Higham 1988, with a floor so the
    /// result is definite, not only semi-definite).
    Nearest,
    /// Isotropic weights per block as SE-Sync reads g2o files: `3 / tr(Ω_t⁻¹)` for the
    /// translation and `3 / tr(Ω_R⁻¹)` for the rotation, the cross terms dropped.
    Isotropic,
}

/// Eigenvalue floor of [`Repair::Nearest`], relative to the largest: a condition number of at
/// most 1e6 keeps the repaired direction weak but the Cholesky well posed.
pub const NEAREST_PD_FLOOR: f64 = 1e-6;

/// Reads a file; with no `FIX` line the first vertex is fixed (GTSAM's and g2o's gauge).
pub fn read(path: &Path) -> Result<G2oGraph> {
    read_with(path, Repair::Refuse)
}

/// [`read`] with a policy for indefinite information matrices.
pub fn read_with(path: &Path, repair: Repair) -> Result<G2oGraph> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_with(&text, &path.display().to_string(), repair)
}

/// Parses the text of a g2o file; `name` is used in error messages.
pub fn parse(text: &str, name: &str) -> Result<G2oGraph> {
    parse_with(text, name, Repair::Refuse)
}

/// [`parse`] with a policy for indefinite information matrices.
pub fn parse_with(text: &str, name: &str, repair: Repair) -> Result<G2oGraph> {
    let mut vertex_ids = Vec::new();
    let mut poses = Vec::new();
    let mut index_of = HashMap::new();
    let mut raw_edges = Vec::new();
    let mut fixes = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let lineno = k + 1;
        let at = || format!("{name}:{lineno}");
        let mut fields = line.split_whitespace();
        let Some(tag) = fields.next() else { continue };
        if tag.starts_with('#') {
            continue;
        }
        let rest: Vec<&str> = fields.collect();
        match tag {
            "VERTEX_SE3:QUAT" => {
                let (id, nums) =
                    ids_and_numbers::<1, 7>(&rest).with_context(|| format!("{}: {tag}", at()))?;
                let pose =
                    pose_from(&nums).with_context(|| format!("{}: {tag} {}", at(), id[0]))?;
                if index_of.insert(id[0], poses.len()).is_some() {
                    bail!("{}: vertex {} defined twice", at(), id[0]);
                }
                vertex_ids.push(id[0]);
                poses.push(pose);
            }
            "EDGE_SE3:QUAT" => {
                let (ids, nums) =
                    ids_and_numbers::<2, 28>(&rest).with_context(|| format!("{}: {tag}", at()))?;
                let ctx = || format!("{}: {tag} {} {}", at(), ids[0], ids[1]);
                let t = pose_from(&nums[..7]).with_context(ctx)?;
                let info = information_from(&nums[7..], repair).with_context(ctx)?;
                raw_edges.push((lineno, ids, t, info));
            }
            "FIX" => {
                if rest.is_empty() {
                    bail!("{}: FIX needs at least one vertex id", at());
                }
                for f in &rest {
                    let id: i64 = f
                        .parse()
                        .map_err(|_| anyhow!("{}: FIX: '{f}' is not an integer id", at()))?;
                    fixes.push((lineno, id));
                }
            }
            other => bail!(
                "{}: unknown tag '{other}' (this reader knows VERTEX_SE3:QUAT, EDGE_SE3:QUAT, FIX)",
                at()
            ),
        }
    }
    if poses.is_empty() {
        bail!("{name}: no VERTEX_SE3:QUAT line");
    }
    let mut graph = PoseGraph::new();
    for p in &poses {
        graph
            .add_node(*p)
            .map_err(|r| anyhow!("{name}: vertex: {r}"))?;
    }
    let mut edges = Vec::with_capacity(raw_edges.len());
    for (lineno, ids, t, info) in raw_edges {
        let node = |id: i64| {
            index_of.get(&id).map(|&n| NodeId(n)).ok_or_else(|| {
                anyhow!(
                    "{name}:{lineno}: EDGE_SE3:QUAT {} {}: vertex {id} is not defined",
                    ids[0],
                    ids[1]
                )
            })
        };
        let (from, to) = (node(ids[0])?, node(ids[1])?);
        graph
            .add_factor(Factor::between(from, to, t, info))
            .map_err(|r| anyhow!("{name}:{lineno}: EDGE_SE3:QUAT {} {}: {r}", ids[0], ids[1]))?;
        edges.push(G2oEdge {
            from,
            to,
            t_from_to: t,
            information: info,
        });
    }
    for (lineno, id) in &fixes {
        let n = index_of
            .get(id)
            .ok_or_else(|| anyhow!("{name}:{lineno}: FIX: vertex {id} is not defined"))?;
        graph
            .fix(NodeId(*n))
            .map_err(|r| anyhow!("{name}:{lineno}: FIX {id}: {r}"))?;
    }
    if fixes.is_empty() {
        graph.fix(NodeId(0)).expect("the graph has a first node");
    }
    Ok(G2oGraph {
        graph,
        vertex_ids,
        edges,
    })
}

fn ids_and_numbers<const I: usize, const N: usize>(
    fields: &[&str],
) -> Result<([i64; I], [f64; N])> {
    if fields.len() != I + N {
        bail!(
            "expected {} ids and {} numbers, found {} fields",
            I,
            N,
            fields.len()
        );
    }
    let mut ids = [0i64; I];
    for (k, f) in fields[..I].iter().enumerate() {
        ids[k] = f
            .parse()
            .map_err(|_| anyhow!("'{f}' is not an integer vertex id"))?;
    }
    let mut nums = [0.0; N];
    for (k, f) in fields[I..].iter().enumerate() {
        let v: f64 = f
            .parse()
            .map_err(|_| anyhow!("field {}: '{f}' is not a number", I + k + 1))?;
        if !v.is_finite() {
            bail!("field {}: '{f}' is not finite", I + k + 1);
        }
        nums[k] = v;
    }
    Ok((ids, nums))
}

fn pose_from(n: &[f64]) -> Result<Pose> {
    let q = Quaternion::new(n[6], n[3], n[4], n[5]);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOL {
        bail!(
            "quaternion ({} {} {} {}) has norm {norm}, not 1",
            n[3],
            n[4],
            n[5],
            n[6]
        );
    }
    Ok(Pose::from_parts(
        Translation3::new(n[0], n[1], n[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

fn information_from(upper: &[f64], repair: Repair) -> Result<Matrix6<f64>> {
    let mut m = Matrix6::zeros();
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            m[(r, c)] = upper[k];
            m[(c, r)] = upper[k];
            k += 1;
        }
    }
    if m.cholesky().is_some() {
        return Ok(m);
    }
    let repaired = match repair {
        Repair::Refuse => bail!(
            "information matrix is not positive definite \
             (--repair-information nearest|isotropic replaces it)"
        ),
        Repair::Nearest => nearest_positive_definite(&m),
        Repair::Isotropic => isotropic(&m)?,
    };
    if repaired.cholesky().is_none() {
        bail!("information matrix is not positive definite, and its repair is not either");
    }
    Ok(repaired)
}

/// See [`Repair::Nearest`].
pub fn nearest_positive_definite(m: &Matrix6<f64>) -> Matrix6<f64> {
    let eig = m.symmetric_eigen();
    let top = eig.eigenvalues.amax();
    let floor = NEAREST_PD_FLOOR * top;
    let d = eig.eigenvalues.map(|l| l.max(floor));
    let out = eig.eigenvectors * Matrix6::from_diagonal(&d) * eig.eigenvectors.transpose();
    (out + out.transpose()) * 0.5
}

/// See [`Repair::Isotropic`].
pub fn isotropic(m: &Matrix6<f64>) -> Result<Matrix6<f64>> {
    let weight = |k: usize| -> Result<f64> {
        let blk = m.fixed_view::<3, 3>(k, k).into_owned();
        let inv = blk.try_inverse().ok_or_else(|| {
            anyhow!(
                "its {} block is singular",
                if k == 0 { "translation" } else { "rotation" }
            )
        })?;
        let w = 3.0 / inv.trace();
        if !(w.is_finite() && w > 0.0) {
            bail!(
                "its {} block gives no positive isotropic weight (3 / tr(Ω⁻¹) = {w})",
                if k == 0 { "translation" } else { "rotation" }
            );
        }
        Ok(w)
    };
    let (t, r) = (weight(0)?, weight(3)?);
    Ok(Matrix6::from_diagonal(&nalgebra::Vector6::new(
        t, t, t, r, r, r,
    )))
}

/// The graph's current poses with the file's vertex ids, its edges and fixed vertices.
pub fn to_string(g: &G2oGraph) -> String {
    let mut out = String::new();
    for (n, id) in g.vertex_ids.iter().enumerate() {
        let p = g.graph.pose(NodeId(n)).expect("one pose per vertex id");
        out.push_str("VERTEX_SE3:QUAT ");
        write!(out, "{id}").unwrap();
        push_pose(&mut out, &p);
        out.push('\n');
    }
    for e in &g.edges {
        write!(
            out,
            "EDGE_SE3:QUAT {} {}",
            g.vertex_ids[e.from.0], g.vertex_ids[e.to.0]
        )
        .unwrap();
        push_pose(&mut out, &e.t_from_to);
        for r in 0..6 {
            for c in r..6 {
                write!(out, " {}", e.information[(r, c)]).unwrap();
            }
        }
        out.push('\n');
    }
    for (n, id) in g.vertex_ids.iter().enumerate() {
        if g.graph.is_fixed(NodeId(n)) {
            writeln!(out, "FIX {id}").unwrap();
        }
    }
    out
}

/// Shortest decimal that reads back to the same f64, so a round trip is exact.
fn push_pose(out: &mut String, p: &Pose) {
    let t = p.translation.vector;
    let q = p.rotation.coords; // (x, y, z, w)
    write!(
        out,
        " {} {} {} {} {} {} {}",
        t.x, t.y, t.z, q.x, q.y, q.z, q.w
    )
    .unwrap();
}

/// Writes [`to_string`] to `path`.
pub fn write(g: &G2oGraph, path: &Path) -> Result<()> {
    std::fs::write(path, to_string(g)).with_context(|| format!("writing {}", path.display()))
}
