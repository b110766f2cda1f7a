//! The analytic ray caster against the mesh caster it replaced (`reference::MeshWorld`), on
//! random rays in a scene with T-junctions, a crossing, niches, a sloped roadway with unequal
//! mitres, a portal from the surface, relief, clutter and a building. The mesh approximates
//! the relief linearly between vertices every `mesh_step_m` (and its corners move along the
//! averaged normal), so ranges agree to millimetres, not exactly; the test reports the
//! distribution of the differences.

use minenav::sim::world::reference::MeshWorld;
use minenav::sim::world::spec::NetworkSpec;
use minenav::sim::world::{HitObject, World};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SCENE: &str = r#"
mesh_step_m = 0.25

[[roadways]]
name = "main"
points = [[0, 0, 0], [120, 0, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }

[[roadways]]
name = "branch"
points = [[40, 0, 0], [40, 60, 0]]
section = { shape = "rectangle", width_m = 4.5, height_m = 3.5 }

[[roadways]]
name = "cross"
points = [[80, -40, 0], [80, 40, 0]]
section = { shape = "trapezoid", width_m = 4.8, height_m = 3.8 }
relief = { amplitude_m = 0.08, wavelength_m = 3.0 }

[[roadways]]
name = "incline"
start = [110, 0, 0]
segments = [
  { length_m = 30.0, heading_deg = 20.0, slope_deg = 6.0 },
  { length_m = 25.0, heading_deg = 45.0, slope_deg = 9.0 },
  { length_m = 25.0, heading_deg = 60.0, slope_deg = 12.0 },
]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
open_start = true
open_end = true

[[chambers]]
roadway = "main"
chainage_m = 20.0
side = "right"
width_m = 5.0
depth_m = 4.0
height_m = 3.0

[[chambers]]
roadway = "branch"
chainage_m = 30.0
side = "left"
width_m = 4.0
depth_m = 3.0
height_m = 2.8

[[clutter.pipes]]
roadway = "main"
side = "left"
height_m = 2.2
diameter_m = 0.3

[[clutter.pipes]]
roadway = "cross"
side = "right"
height_m = 1.8
diameter_m = 0.08

[[clutter.roof_bolts]]
roadway = "main"

[[clutter.roof_bolts]]
roadway = "incline"

[[clutter.boxes]]
base_centre = [60.0, -1.5, 0.0]
size_m = [2.0, 1.0, 1.2]

[[targets]]
id = 1
centre = [40.0, 2.0, 2.0]

[[decoys]]
centre = [80.0, -10.0, 1.5]

# Wide enough that rays from the surface do not leave it sideways within the range (past
# its sides there is no surface in either caster, and the mesh sees the tubes from outside).
[surface]
min_en = [-150, -200]
max_en = [350, 300]
height_m = 12.0

[[surface.buildings]]
base_centre = [170.0, 90.0, 12.0]
size_m = [10.0, 8.0, 6.0]
"#;

fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn analytic_caster_agrees_with_the_mesh_caster() {
    let spec: NetworkSpec = toml::from_str(SCENE).expect("scene parses");
    let mesh = MeshWorld::build(&spec, 11).expect("mesh world builds");
    let world = World::build_analytic(&spec, 11).expect("world builds");
    eprintln!(
        "mesh: {} triangles; analytic world: {} solid triangles",
        mesh.triangle_count(),
        world.triangle_count()
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // Origins: random free points, 350 underground (below the ground, 12 m), 50 above.
    let mut origins = Vec::new();
    let (mut below, mut above) = (0, 0);
    while below + above < 400 {
        let p = Vector3::new(
            rng.random_range(-5.0..200.0),
            rng.random_range(-45.0..120.0),
            rng.random_range(-1.0..20.0),
        );
        if !world.is_free(&p) {
            continue;
        }
        if p.z < 12.0 && below < 350 {
            below += 1;
        } else if p.z >= 12.0 && above < 50 {
            above += 1;
        } else {
            continue;
        }
        origins.push(p);
    }
    let (mut diffs, mut cos_diffs) = (Vec::new(), Vec::new());
    let (mut rays, mut both_miss, mut one_miss, mut other_object) = (0, 0, 0, 0);
    // Where the two disagree by more than 2 cm: is the analytic hit where the free space (as
    // `World::is_free` defines it) really ends, and the mesh passed through a wall it should
    // have kept (its pass-through test uses the exact regions, its triangles are chords: where
    // two regions' walls nearly coincide, both can pass)?
    let (mut mesh_leaks, mut unexplained) = (0, 0);
    let exit_is_real = |o: &Vector3<f64>, d: &Vector3<f64>, t: f64| {
        world.is_free(&(o + d * (t - 0.005))) && !world.is_free(&(o + d * (t + 0.005)))
    };
    let mut worst: Vec<(f64, Vector3<f64>, Vector3<f64>, String)> = Vec::new();
    for o in &origins {
        for _ in 0..250 {
            let z: f64 = rng.random_range(-1.0..1.0);
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let r = (1.0 - z * z).sqrt();
            let d = Vector3::new(r * a.cos(), r * a.sin(), z);
            rays += 1;
            let m = mesh.cast_with(o, &d, 120.0, true);
            let w = world.cast_with(o, &d, 120.0, true);
            match (m, w) {
                (None, None) => both_miss += 1,
                (Some(m), Some(w)) => {
                    let dr = (m.range - w.range).abs();
                    diffs.push(dr);
                    if m.object != w.object {
                        other_object += 1;
                    } else if m.object == HitObject::Rock || m.object == HitObject::Ground {
                        cos_diffs.push((m.cos_incidence - w.cos_incidence).abs());
                        assert_eq!(m.reflectivity as f32, w.reflectivity as f32);
                    }
                    if dr > 0.02 {
                        if m.range > w.range && exit_is_real(o, &d, w.range) {
                            mesh_leaks += 1;
                        } else {
                            unexplained += 1;
                            worst.push((dr, *o, d, format!("mesh {m:?} analytic {w:?}")));
                        }
                    }
                }
                (m, w) => {
                    one_miss += 1;
                    if let (None, Some(w)) = (m, w)
                        && exit_is_real(o, &d, w.range)
                    {
                        mesh_leaks += 1;
                    } else {
                        unexplained += 1;
                        worst.push((f64::INFINITY, *o, d, format!("mesh {m:?} analytic {w:?}")));
                    }
                }
            }
        }
    }
    diffs.sort_by(f64::total_cmp);
    cos_diffs.sort_by(f64::total_cmp);
    let within = |tol: f64| diffs.iter().filter(|&&x| x <= tol).count() as f64 / diffs.len() as f64;
    eprintln!(
        "{rays} rays: {} hit in both, {both_miss} missed in both, {one_miss} hit in one only, \
         {other_object} hit another object",
        diffs.len()
    );
    eprintln!(
        "|Δrange|: median {:.2e} m, p90 {:.2e}, p99 {:.2e}, p99.9 {:.2e}, max {:.2e}; within \
         1 mm {:.2}%, 5 mm {:.2}%, 2 cm {:.3}%",
        quantile(&diffs, 0.5),
        quantile(&diffs, 0.9),
        quantile(&diffs, 0.99),
        quantile(&diffs, 0.999),
        diffs.last().copied().unwrap_or(0.0),
        100.0 * within(1e-3),
        100.0 * within(5e-3),
        100.0 * within(2e-2),
    );
    eprintln!(
        "|Δcos incidence| on rock/ground: median {:.2e}, p99 {:.2e}",
        quantile(&cos_diffs, 0.5),
        quantile(&cos_diffs, 0.99)
    );
    eprintln!(
        "differences > 2 cm or a miss in one: {mesh_leaks} where the mesh passed through a real \
         wall (the analytic hit is where is_free ends), {unexplained} others"
    );
    worst.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (dr, o, d, what) in worst.iter().take(12) {
        eprintln!("  Δ {dr:.4} from {o:?} along {d:?}: {what}");
    }
    assert!(diffs.len() > rays / 2, "most rays hit something");
    // The mesh's chords (relief sampled every mesh_step_m, up to ~1 cm of sagitta for the
    // shortest relief wavelengths) and its corner vertices (moved along the averaged normal,
    // where the exact surface's corner moves by r / cos(half the corner angle)) make the
    // millimetre differences; the few larger ones are at junction corners and dead-end faces
    // where two regions' walls nearly coincide (printed above).
    assert!(quantile(&diffs, 0.5) < 1e-3, "median within 1 mm");
    assert!(within(5e-3) > 0.97, "97% of the ranges within 5 mm");
    assert!(within(2e-2) > 0.997, "99.7% within 2 cm");
    assert!(unexplained * 500 < rays, "large differences are rare");
    assert!(
        (one_miss + other_object) * 2000 < rays,
        "hits agree on what they hit"
    );
}

/// `World::cast_fan` (rays from one origin traced as packets) gives every ray what
/// `World::cast_with` gives it alone: LiDAR-like columns of 128 beams at random azimuths and
/// tilts, fans of random directions (mixed octants, so packets split), and skipped rays.
/// Both use the same triangle test, so a ray that meets the same triangle gets the same bits.
/// Where a ray meets two triangles at a shared edge (t within f32 rounding of each other) the
/// packet, whose box test is a little more generous, may find the other one first: then the
/// ranges agree to 10 µm. Anything else fails.
#[test]
fn fans_give_what_single_rays_give() {
    let spec: NetworkSpec = toml::from_str(SCENE).expect("scene parses");
    let world = World::build(&spec, 11).expect("world builds");
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (mut rays, mut hits, mut exact) = (0, 0, 0);
    let mut fans = 0;
    while fans < 600 {
        let o = Vector3::new(
            rng.random_range(-5.0..200.0),
            rng.random_range(-45.0..120.0),
            rng.random_range(-1.0..20.0),
        );
        // Underground mostly (nearly every ray hits there), one in ten above the surface.
        if !world.is_free(&o) || (o.z > 12.0 && fans % 10 != 0) {
            continue;
        }
        fans += 1;
        let dirs: Vec<Vector3<f64>> = if fans % 2 == 0 {
            // A column: 128 beams from +22.5° to −22.5°, the sensor tilted.
            let az: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let tilt: f64 = rng.random_range(-0.3..0.3);
            (0..128)
                .map(|b| {
                    let el = (22.5 - 45.0 * b as f64 / 127.0f64).to_radians() + tilt;
                    Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
                })
                .collect()
        } else {
            (0..20)
                .map(|_| {
                    let z: f64 = rng.random_range(-1.0..1.0);
                    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    let r = (1.0 - z * z).sqrt();
                    Vector3::new(r * a.cos(), r * a.sin(), z)
                })
                .collect()
        };
        let skip: Vec<bool> = dirs.iter().map(|_| rng.random_bool(0.05)).collect();
        let mut out = vec![None; dirs.len()];
        world.cast_fan(&o, &dirs, &skip, 120.0, true, &mut out);
        for ((d, &skip), fan) in dirs.iter().zip(&skip).zip(&out) {
            rays += 1;
            let single = if skip {
                None
            } else {
                world.cast_with(&o, d, 120.0, true)
            };
            match (fan, single) {
                (None, None) => {}
                (Some(f), Some(s)) if (f.range - s.range).abs() <= 1e-5 && f.object == s.object => {
                    hits += 1;
                    exact += (f == &s) as usize;
                }
                (f, s) => panic!("origin {o:?} dir {d:?}: fan {f:?}, single ray {s:?}"),
            }
        }
    }
    eprintln!("{rays} rays in {fans} fans: {hits} hits, {exact} of them identical");
    assert!(
        hits * 10 > rays * 8,
        "most rays hit something ({hits} of {rays})"
    );
    assert!(
        exact * 1000 >= hits * 995,
        "edge ties are rare: {exact} of {hits} identical"
    );
}
