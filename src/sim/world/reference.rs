//! The mesh ray caster, the simulator's default (`World::build`): the roadways' tubes, caps
//! and the ground meshed at `mesh_step_m` with the relief baked into the vertices, clutter and
//! buildings, one parry3d BVH, and a pass-through of every rock hit that lies inside another
//! region. `MeshWorld` pairs a world with this mesh explicitly, to check the analytic caster
//! against it.

use nalgebra::Vector3;
use parry3d::math::Vector as PVec;
use parry3d::query::Ray;
use parry3d::shape::{CompositeShapeRef, TriMesh};

use super::build::{NO_SPACE, TriInfo};
use super::space::INSIDE_MARGIN;
use super::spec::NetworkSpec;
use super::{Hit, World, object_of};

/// After passing through a surface that is not one (a junction's wall), the ray restarts this
/// far beyond it.
const PASS_THROUGH_STEP: f64 = 2e-3;
/// At most this many pass-throughs per ray (a crossing of several roadways needs a few).
const MAX_PASS_THROUGH: usize = 32;

/// A world together with the full triangle mesh of its surfaces.
pub struct MeshWorld {
    pub world: World,
    mesh: TriMesh,
    infos: Vec<TriInfo>,
}

impl MeshWorld {
    /// Builds the world (as [`World::build`]) and the mesh of everything.
    pub fn build(spec: &NetworkSpec, seed: u64) -> anyhow::Result<MeshWorld> {
        let (world, full) = World::build_parts(spec, seed, true)?;
        let (mesh, infos) = full.ok_or_else(|| anyhow::anyhow!("network: no triangles"))?;
        Ok(MeshWorld { world, mesh, infos })
    }

    /// Number of triangles in the full mesh.
    pub fn triangle_count(&self) -> usize {
        self.infos.len()
    }

    /// [`World::cast_with`] through the mesh.
    pub fn cast_with(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_range: f64,
        decoys: bool,
    ) -> Option<Hit> {
        mesh_cast(
            &self.world,
            &self.mesh,
            &self.infos,
            origin,
            dir,
            max_range,
            decoys,
        )
    }
}

/// The mesh caster: what `World::cast_with` runs for a world from `World::build` (the default;
/// `World::build_analytic` / `MINENAV_CASTER=analytic` give the analytic caster instead).
pub(super) fn mesh_cast(
    w: &World,
    mesh: &TriMesh,
    infos: &[TriInfo],
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    max_range: f64,
    decoys: bool,
) -> Option<Hit> {
    {
        let (limit, sphere_hit) = w.nearest_sphere(origin, dir, max_range, decoys);
        let local = origin - w.origin;
        let d = PVec::new(dir.x as f32, dir.y as f32, dir.z as f32);
        let mut t0 = 0.0;
        for _ in 0..MAX_PASS_THROUGH {
            let o = local + dir * t0;
            let ray = Ray::new(PVec::new(o.x as f32, o.y as f32, o.z as f32), d);
            let Some((tri, toi)) =
                CompositeShapeRef(mesh).cast_local_ray(&ray, (limit - t0) as f32, true)
            else {
                return sphere_hit;
            };
            let t = t0 + toi as f64;
            let info = &infos[tri as usize];
            if info.space != NO_SPACE {
                let p = origin + dir * t;
                let own = info.space as usize;
                // (`depth > INSIDE_MARGIN`, skipping the relief where the nominal depth decides)
                let inside_other = w
                    .grid
                    .candidates(&p)
                    .any(|i| i != own && w.inside_region(i, &p, INSIDE_MARGIN));
                if inside_other {
                    t0 = t + PASS_THROUGH_STEP;
                    if t0 >= limit {
                        return sphere_hit;
                    }
                    continue;
                }
            }
            let n = info.normal;
            let cos = (n[0] as f64 * dir.x + n[1] as f64 * dir.y + n[2] as f64 * dir.z).abs();
            return Some(Hit {
                range: t,
                reflectivity: info.reflectivity as f64,
                cos_incidence: cos,
                retro: false,
                object: object_of(info.kind),
            });
        }
        sphere_hit
    }
}
