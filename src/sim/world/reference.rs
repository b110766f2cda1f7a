//! The mesh ray caster, the simulator's default (`World::build`): the roadways' tubes, caps
//! and the ground meshed at `mesh_step_m` with the relief baked into the vertices, clutter and
//! buildings, one BVH (`bvh.rs`), and a pass-through of every rock hit that lies inside another
//! region. `MeshWorld` pairs a world with this mesh explicitly, to check the analytic caster
//! against it.

use nalgebra::Vector3;

use super::build::TriInfo;
use super::bvh::TriBvh;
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
    let real = |info: &TriInfo, t: f32| {
        if !info.shared {
            return true;
        }
        let p = origin + dir * t as f64;
        let own = info.space as usize;
        // (`depth > INSIDE_MARGIN`, skipping the relief where the nominal depth decides)
        !w.grid
            .candidates(&p)
            .any(|i| i != own && w.inside_region(i, &p, INSIDE_MARGIN))
    };
    match mesh.cast(w.mesh_point(origin), f32_dir(dir), 0.0, limit as f32, real) {
        Some((info, t)) if (t as f64) < limit => Some(solid_hit(&info, t, dir)),
        _ => sphere_hit,
    }
}
