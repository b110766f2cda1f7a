//! The simulated mine: roadway geometry, ray casting, free-space queries.
//!
//! `World::build` turns the scenario's `[network]` table ([`spec::NetworkSpec`]) into
//! free-space regions, triangle meshes (an obvhs CWBVH, `bvh.rs`) and analytic spheres
//! (targets, decoys).
//! Free space is the union of roadway pieces, niches and the surface's open air; a ray's first
//! real surface is where it leaves that union, which is what makes junctions, crossings, niche
//! openings and portals (see `space.rs`).
//!
//! Two casters compute it. The default casts through one mesh of every surface (roadway tubes
//! meshed at `mesh_step_m` with the relief baked into the vertices, caps, ground, clutter) and
//! passes through each rock hit that lies inside another region (`reference.rs`); walls wholly
//! inside another region are left out of the mesh at build. The analytic
//! caster (`cast.rs`, `World::build_analytic` or `MINENAV_CASTER=analytic`) intersects the
//! regions exactly, relief included, and keeps a BVH for the solids only; it agrees with the
//! mesh to millimetres (tests/sim_world_caster_vs_mesh.rs) and has none of the mesh's leaks
//! where two regions' walls nearly coincide, but is slower (~2.1 vs 4.7 M rays/s/core on
//! benches/raycast.rs, one ray at a time). The OS1 model casts each column's beams, which
//! share an origin, through `World::cast_fan`: the mesh caster traces them as packets of 8
//! (`bvh.rs`), ~8 M rays/s/core.
//!
//! The meshes are stored in f32 (the BVH's precision) relative to the network's centre, so over
//! a few km the rounding stays below 0.2 mm.

pub mod build;
pub mod bvh;
#[doc(hidden)]
pub mod cast;
#[doc(hidden)]
pub mod reference;
pub mod relief;
pub mod section;
pub mod space;
pub mod spec;
pub mod validate;

use build::{RoadwayInfo, SpaceSurface, SurfaceKind, TriInfo};
use bvh::{PACKET, TriBvh};
use nalgebra::Vector3;
use relief::ReliefField;
use section::Section;
use space::{Space, SpaceGrid};
use spec::{NetworkSpec, SpecError};

/// RNG stream ids (ChaCha `set_stream`) of the world, distinct from the sensors' streams.
pub const RNG_STREAM_RELIEF: u64 = 0x5749_0001;

/// A spherical target in G.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Target {
    pub id: u32,
    pub centre: Vector3<f64>,
    pub radius: f64,
    pub reflectivity: f64,
}

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HitObject {
    /// Roadway or niche rock (walls, roof, floor, dead-end faces).
    Rock,
    /// The surface area's ground.
    Ground,
    /// Pipes, cables, roof bolts, boxes.
    Clutter,
    /// A building on the surface.
    Building,
    /// The target with this id.
    Target(u32),
    /// The decoy with this index in `network.decoys`.
    Decoy(usize),
    /// Airborne dust (`[reality.lidars]`, never in the world's geometry).
    Dust,
    /// The mover with this index in `reality.movers`.
    Mover(usize),
}

/// A ray's first real surface.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin, m.
    pub range: f64,
    /// Reflectivity of the surface, 0..1.
    pub reflectivity: f64,
    /// |cos| of the angle between the ray and the surface normal.
    pub cos_incidence: f64,
    /// True for retro-reflective surfaces (targets, decoys) whose return does not dim with
    /// the angle of incidence.
    pub retro: bool,
    pub object: HitObject,
}

/// A sphere the ray caster tests analytically.
#[derive(Clone, Copy, Debug)]
struct Sphere {
    centre: Vector3<f64>,
    radius: f64,
    reflectivity: f64,
    object: HitObject,
}

/// The built, ray-castable world. Immutable, `Sync`: scans cast from many threads.
pub struct World {
    /// Unique per built world (keys the caster's per-thread cache).
    id: u64,
    /// World position of the solids' mesh coordinate origin.
    origin: Vector3<f64>,
    /// Clutter and buildings (None if there are none).
    solids: Option<TriBvh<TriInfo>>,
    /// The full mesh of the mesh caster (see `build`); None: the analytic caster.
    mesh_caster: Option<TriBvh<TriInfo>>,
    sections: Vec<Section>,
    spaces: Vec<Space>,
    surfaces: Vec<SpaceSurface>,
    grid: SpaceGrid,
    relief: ReliefField,
    roadways: Vec<RoadwayInfo>,
    targets: Vec<Target>,
    spheres: Vec<Sphere>,
}

impl World {
    /// Validates the spec and builds the geometry. The seed draws the wall relief. Errors are
    /// [`SpecError`]s (downcast to get the field path) with the offending key named.
    ///
    /// The rays are cast through the mesh of every surface (still the faster caster, see
    /// `cast.rs`); with `MINENAV_CASTER=analytic` in the environment the world is built as by
    /// [`World::build_analytic`] instead.
    pub fn build(spec: &NetworkSpec, seed: u64) -> anyhow::Result<World> {
        if std::env::var_os("MINENAV_CASTER").is_some_and(|v| v == "analytic") {
            return Self::build_analytic(spec, seed);
        }
        let (mut world, full) = Self::build_parts(spec, seed, true)?;
        world.mesh_caster = full;
        Ok(world)
    }

    /// As [`World::build`], casting the regions analytically (exact relief surfaces, no
    /// roadway mesh; slower today on the benches, kept to check against and to improve).
    #[doc(hidden)]
    pub fn build_analytic(spec: &NetworkSpec, seed: u64) -> anyhow::Result<World> {
        Ok(Self::build_parts(spec, seed, false)?.0)
    }

    /// The world, and with `mesh_rock` the full triangle mesh of the old caster (regions'
    /// boundaries included) and its per-triangle data, in the world's mesh frame.
    fn build_parts(
        spec: &NetworkSpec,
        seed: u64,
        mesh_rock: bool,
    ) -> anyhow::Result<(World, Option<TriBvh<TriInfo>>)> {
        spec.validate()?;
        let relief = ReliefField::new(seed);
        let built = build::build(spec, &relief, mesh_rock)?;
        if built.spaces.is_empty() {
            anyhow::bail!("network: the geometry has no surfaces");
        }
        // The mesh frame: the centre of the regions' bounds (rounded), so f32 stays precise.
        let (mut lo, mut hi) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        for s in &built.spaces {
            let (a, b) = match s {
                Space::Piece(_) => s.bounds(&built.sections, 0.0),
                Space::Air(air) => (
                    [air.min_en[0], air.min_en[1], air.ground],
                    [air.max_en[0], air.max_en[1], air.ground],
                ),
            };
            lo = lo.inf(&Vector3::from(a));
            hi = hi.sup(&Vector3::from(b));
        }
        for v in &built.vertices {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        let origin = ((lo + hi) * 0.5).map(|c| c.round());
        let vertices: Vec<[f32; 3]> = built
            .vertices
            .iter()
            .map(|v| {
                let r = v - origin;
                [r.x as f32, r.y as f32, r.z as f32]
            })
            .collect();
        let (solid_tris, solid_infos): (Vec<[u32; 3]>, Vec<TriInfo>) = built
            .triangles
            .iter()
            .zip(&built.infos)
            .filter(|(_, info)| info.space == build::NO_SPACE)
            .map(|(t, i)| (*t, *i))
            .unzip();
        let solids = TriBvh::new(&vertices, &solid_tris, &solid_infos);
        let full = if mesh_rock {
            TriBvh::new(&vertices, &built.triangles, &built.infos)
        } else {
            None
        };
        static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let mut world = World {
            id: NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            origin,
            solids,
            mesh_caster: None,
            sections: built.sections,
            spaces: built.spaces,
            surfaces: built.surfaces,
            grid: built.grid,
            relief,
            roadways: built.roadways,
            targets: Vec::new(),
            spheres: Vec::new(),
        };
        for (i, t) in spec.targets.iter().enumerate() {
            let centre = Vector3::from(t.centre);
            world.check_clear(&centre, t.radius_m, &format!("network.targets[{i}].centre"))?;
            world.targets.push(Target {
                id: t.id,
                centre,
                radius: t.radius_m,
                reflectivity: t.reflectivity,
            });
            world.spheres.push(Sphere {
                centre,
                radius: t.radius_m,
                reflectivity: t.reflectivity,
                object: HitObject::Target(t.id),
            });
        }
        for (i, d) in spec.decoys.iter().enumerate() {
            let centre = Vector3::from(d.centre);
            world.check_clear(&centre, d.radius_m, &format!("network.decoys[{i}].centre"))?;
            world.spheres.push(Sphere {
                centre,
                radius: d.radius_m,
                reflectivity: d.reflectivity,
                object: HitObject::Decoy(i),
            });
        }
        Ok((world, full))
    }

    /// A sphere must sit in free space, clear of every wall by its radius plus the relief.
    fn check_clear(&self, c: &Vector3<f64>, radius: f64, field: &str) -> Result<(), SpecError> {
        let best = self
            .grid
            .candidates(c)
            .map(|i| {
                let amp = match &self.spaces[i] {
                    Space::Piece(p) => p.relief_amplitude,
                    Space::Air(_) => 0.0,
                };
                self.spaces[i].depth(c, &self.sections, &self.relief) - amp
            })
            .fold(f64::NEG_INFINITY, f64::max);
        if best >= radius {
            Ok(())
        } else if best > 0.0 || self.is_free(c) {
            Err(SpecError::new(
                field,
                format!(
                    "[{:.3}, {:.3}, {:.3}] is only {best:.3} m from a wall (after relief): a \
                     sphere of radius {radius} m would be buried in it",
                    c.x, c.y, c.z
                ),
            ))
        } else {
            Err(SpecError::new(
                field,
                format!(
                    "[{:.3}, {:.3}, {:.3}] is not inside any roadway, niche or the surface area",
                    c.x, c.y, c.z
                ),
            ))
        }
    }

    /// The targets, in the order of `network.targets`.
    pub fn targets(&self) -> &[Target] {
        &self.targets
    }

    /// Number of triangles in the mesh the caster uses (the solids' only, for the analytic
    /// caster).
    pub fn triangle_count(&self) -> usize {
        self.mesh_caster
            .as_ref()
            .or(self.solids.as_ref())
            .map_or(0, TriBvh::len)
    }

    /// True if p is in free space: inside a roadway, niche or the surface's air (relief
    /// included), and not inside a target or decoy sphere. (Clutter is not checked.)
    pub fn is_free(&self, p: &Vector3<f64>) -> bool {
        self.grid
            .candidates(p)
            .any(|i| self.spaces[i].depth(p, &self.sections, &self.relief) > 0.0)
            && !self
                .spheres
                .iter()
                .any(|s| (p - s.centre).norm_squared() < s.radius * s.radius)
    }

    /// Height of the floor (or the surface's ground) under the point `p`: the highest floor at
    /// or below `p.z` among the regions whose footprint holds (p.x, p.y). None if there is none
    /// (outside every region, or below every floor). Give p a little above the floor you mean
    /// (e.g. a route waypoint's height plus 1 m): in a portal the ground and the ramp's floor
    /// share a footprint.
    pub fn floor_height(&self, p: &Vector3<f64>) -> Option<f64> {
        let mut best: Option<f64> = None;
        for space in &self.spaces {
            let z = match space {
                Space::Piece(piece) => {
                    let c = piece.coords(p);
                    let s = &self.sections[piece.section];
                    if c.end_depth < 0.0 || c.y.abs() > s.half_width {
                        continue;
                    }
                    piece.v0.z + c.u * piece.dz
                }
                Space::Air(air) => {
                    if air.depth(&Vector3::new(p.x, p.y, air.ground + 1.0)) < 0.0 {
                        continue;
                    }
                    air.ground
                }
            };
            if z <= p.z {
                best = Some(best.map_or(z, |b: f64| b.max(z)));
            }
        }
        best
    }

    /// Floor-centre point of roadway `name` at horizontal chainage `chainage_m` from its first
    /// point, and the roadway's horizontal unit direction there.
    pub fn roadway_point(
        &self,
        name: &str,
        chainage_m: f64,
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let info = self.roadways.iter().find(|r| r.name == name)?;
        let (pi, u) = build::locate(info, chainage_m)?;
        let Space::Piece(piece) = &self.spaces[pi] else {
            return None;
        };
        Some((
            piece.point(u, 0.0, 0.0),
            Vector3::new(piece.d[0], piece.d[1], 0.0),
        ))
    }

    /// Horizontal length of roadway `name`, m.
    pub fn roadway_length(&self, name: &str) -> Option<f64> {
        let info = self.roadways.iter().find(|r| r.name == name)?;
        info.chainage.last().copied()
    }

    /// First real surface along the ray `origin + t·dir` (dir a unit vector), t ≤ max_range.
    /// Decoys are included.
    pub fn cast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, max_range: f64) -> Option<Hit> {
        self.cast_with(origin, dir, max_range, true)
    }

    /// The nearest target or decoy sphere within `max_range` (decoys only if `decoys`), and the
    /// range to search the rest of the world up to (the sphere's, or `max_range`).
    pub(super) fn nearest_sphere(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_range: f64,
        decoys: bool,
    ) -> (f64, Option<Hit>) {
        let mut limit = max_range;
        let mut sphere_hit: Option<Hit> = None;
        for s in &self.spheres {
            if !decoys && matches!(s.object, HitObject::Decoy(_)) {
                continue;
            }
            if let Some(t) = ray_sphere(origin, dir, &s.centre, s.radius)
                && t < limit
            {
                limit = t;
                let n = (origin + dir * t - s.centre) / s.radius;
                sphere_hit = Some(Hit {
                    range: t,
                    reflectivity: s.reflectivity,
                    cos_incidence: n.dot(dir).abs(),
                    retro: true,
                    object: s.object,
                });
            }
        }
        (limit, sphere_hit)
    }

    /// [`cast_with`](Self::cast_with) for rays that share `origin`: `out[i]` is the hit along
    /// `dirs[i]` (None where `skip[i]`, a ray not cast). The mesh caster traces them as packets
    /// of neighbouring rays, which is faster for a LiDAR column than one ray at a time.
    pub fn cast_fan(
        &self,
        origin: &Vector3<f64>,
        dirs: &[Vector3<f64>],
        skip: &[bool],
        max_range: f64,
        decoys: bool,
        out: &mut [Option<Hit>],
    ) {
        assert!(
            skip.len() == dirs.len() && out.len() == dirs.len(),
            "one result per ray"
        );
        let Some(mesh) = &self.mesh_caster else {
            for ((d, &skip), out) in dirs.iter().zip(skip).zip(out) {
                *out = (!skip)
                    .then(|| self.cast_with(origin, d, max_range, decoys))
                    .flatten();
            }
            return;
        };
        let chunks = dirs.chunks(PACKET).zip(skip.chunks(PACKET));
        for ((dirs, skip), out) in chunks.zip(out.chunks_mut(PACKET)) {
            reference::mesh_cast_fan(self, mesh, origin, dirs, skip, max_range, decoys, out);
        }
    }

    /// A world point in the meshes' f32 frame.
    #[inline]
    fn mesh_point(&self, p: &Vector3<f64>) -> [f32; 3] {
        let r = p - self.origin;
        [r.x as f32, r.y as f32, r.z as f32]
    }

    /// As [`World::cast`]; `decoys` says whether the decoy spheres are present.
    pub fn cast_with(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
        max_range: f64,
        decoys: bool,
    ) -> Option<Hit> {
        if let Some(mesh) = &self.mesh_caster {
            return reference::mesh_cast(self, mesh, origin, dir, max_range, decoys);
        }
        let (limit, sphere_hit) = self.nearest_sphere(origin, dir, max_range, decoys);
        let rock = self.cast_regions(origin, dir, limit);
        let rock_t = rock.map_or(limit, |h| h.t);
        if let Some(mesh) = &self.solids
            && let Some((info, toi)) = mesh.cast(
                self.mesh_point(origin),
                f32_dir(dir),
                0.0,
                rock_t as f32,
                |_, _| true,
            )
            && (toi as f64) < rock_t
        {
            return Some(solid_hit(&info, toi, dir));
        }
        let Some(hit) = rock else {
            return sphere_hit;
        };
        let p = origin + dir * hit.t;
        let n = self.hit_normal(&hit, &p);
        let (kind, reflectivity) = self.hit_surface(&hit);
        Some(Hit {
            range: hit.t,
            reflectivity,
            cos_incidence: n.dot(dir).abs(),
            retro: false,
            object: object_of(kind),
        })
    }
}

#[inline]
fn f32_dir(d: &Vector3<f64>) -> [f32; 3] {
    [d.x as f32, d.y as f32, d.z as f32]
}

/// The hit on a meshed surface at `toi` along `dir`.
#[inline]
fn solid_hit(info: &TriInfo, toi: f32, dir: &Vector3<f64>) -> Hit {
    let n = info.normal;
    let cos = (n[0] as f64 * dir.x + n[1] as f64 * dir.y + n[2] as f64 * dir.z).abs();
    Hit {
        range: toi as f64,
        reflectivity: info.reflectivity as f64,
        cos_incidence: cos,
        retro: false,
        object: object_of(info.kind),
    }
}

fn object_of(kind: SurfaceKind) -> HitObject {
    match kind {
        SurfaceKind::Rock => HitObject::Rock,
        SurfaceKind::Ground => HitObject::Ground,
        SurfaceKind::Clutter => HitObject::Clutter,
        SurfaceKind::Building => HitObject::Building,
    }
}

/// Smallest t > 0 with |o + t·d − c| = r (d unit); None if the ray misses or starts inside.
#[inline]
fn ray_sphere(o: &Vector3<f64>, d: &Vector3<f64>, c: &Vector3<f64>, r: f64) -> Option<f64> {
    let oc = o - c;
    let b = oc.dot(d);
    let cc = oc.norm_squared() - r * r;
    if cc <= 0.0 {
        return None;
    }
    if b > 0.0 {
        return None;
    }
    let disc = b * b - cc;
    if disc < 0.0 {
        return None;
    }
    Some(-b - disc.sqrt())
}
