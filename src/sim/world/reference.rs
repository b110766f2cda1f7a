//! The mesh ray caster, the simulator's default (`World::build`): the roadways' tubes, caps
//! and the ground meshed at `mesh_step_m` with the relief baked into the vertices, clutter and
//! buildings, one BVH (`bvh.rs`), and a pass-through of every rock hit that lies inside another
//! region. `MeshWorld` pairs a world with this mesh explicitly, to check the analytic caster
//! against it.

use nalgebra::Vector3;

use super::build::TriInfo;
use super::bvh::{PACKET, TriBvh};
use super::space::INSIDE_MARGIN;
use super::spec::NetworkSpec;
use super::{Hit, World, f32_dir, solid_hit};

/// A world together with the full triangle mesh of its surfaces.
pub struct MeshWorld {
    pub world: World,
    mesh: TriBvh<TriInfo>,
}

impl MeshWorld {
    /// Builds the world (as [`World::build`]) and the mesh of everything.
    pub fn build(spec: &NetworkSpec, seed: u64) -> anyhow::Result<MeshWorld> {
        let (world, full) = World::build_parts(spec, seed, true)?;
        let mesh = full.ok_or_else(|| anyhow::anyhow!("network: no triangles"))?;
        Ok(MeshWorld { world, mesh })
    }

    /// Number of triangles in the full mesh.
    pub fn triangle_count(&self) -> usize {
        self.mesh.len()
    }

    /// [`World::cast_with`] through the mesh.
    pub fn cast_with(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_range: f64,
        decoys: bool,
    ) -> Option<Hit> {
        mesh_cast(&self.world, &self.mesh, origin, dir, max_range, decoys)
    }
}

/// The mesh caster: what `World::cast_with` runs for a world from `World::build` (the default;
/// `World::build_analytic` / `MINENAV_CASTER=analytic` give the analytic caster instead).
///
/// A rock triangle whose hit point lies inside another region is a wall that is not one (a
/// junction's, a niche's opening): the BVH is told to look past it, so the nearest real
/// surface comes out of one traversal.
pub(super) fn mesh_cast(
    w: &World,
    mesh: &TriBvh<TriInfo>,
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    max_range: f64,
    decoys: bool,
) -> Option<Hit> {
    let (limit, sphere_hit) = w.nearest_sphere(origin, dir, max_range, decoys);
    let real = |info: &TriInfo, t: f32| is_real(w, info, origin, dir, t);
    match mesh.cast(w.mesh_point(origin), f32_dir(dir), 0.0, limit as f32, real) {
        Some((info, t)) if (t as f64) < limit => Some(solid_hit(&info, t, dir)),
        _ => sphere_hit,
    }
}

/// [`mesh_cast`] for up to [`PACKET`] rays from one origin, traced as packets
/// (`TriBvh::cast_fan`); `out[i]` is what `mesh_cast` gives `dirs[i]`, or None where
/// `skip[i]`.
#[allow(clippy::too_many_arguments)]
pub(super) fn mesh_cast_fan(
    w: &World,
    mesh: &TriBvh<TriInfo>,
    origin: &Vector3<f64>,
    dirs: &[Vector3<f64>],
    skip: &[bool],
    max_range: f64,
    decoys: bool,
    out: &mut [Option<Hit>],
) {
    let n = dirs.len();
    let mut limits = [0.0f64; PACKET];
    let mut limits32 = [0.0f32; PACKET];
    let mut spheres: [Option<Hit>; PACKET] = [None; PACKET];
    let mut dirs32 = [[0.0f32; 3]; PACKET];
    for i in 0..n {
        dirs32[i] = f32_dir(&dirs[i]);
        if !skip[i] {
            let (limit, sphere) = w.nearest_sphere(origin, &dirs[i], max_range, decoys);
            limits[i] = limit;
            limits32[i] = limit as f32;
            spheres[i] = sphere;
        }
    }
    let mut hits = [None; PACKET];
    mesh.cast_fan(
        w.mesh_point(origin),
        &dirs32[..n],
        &limits32[..n],
        |i, info, t| is_real(w, info, origin, &dirs[i], t),
        &mut hits[..n],
    );
    for i in 0..n {
        out[i] = match hits[i] {
            Some((info, t)) if (t as f64) < limits[i] => Some(solid_hit(&info, t, &dirs[i])),
            _ => spheres[i],
        };
    }
}

/// Whether a hit at `t` on `info` is a real surface: not a rock triangle inside another
/// region (`depth > INSIDE_MARGIN`, skipping the relief where the nominal depth decides).
#[inline]
fn is_real(w: &World, info: &TriInfo, origin: &Vector3<f64>, dir: &Vector3<f64>, t: f32) -> bool {
    if !info.shared {
        return true;
    }
    let p = origin + dir * t as f64;
    let own = info.space as usize;
    !w.grid
        .candidates(&p)
        .any(|i| i != own && w.inside_region(i, &p, INSIDE_MARGIN))
}
