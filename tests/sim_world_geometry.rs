//! World geometry: analytic ranges in simple roadways, junctions without phantom walls, dead
//! ends, niches, portals, targets, and validation errors that name the field.

use minenav::sim::world::spec::{NetworkSpec, SpecError};
use minenav::sim::world::{HitObject, World};
use nalgebra::Vector3;

fn network(toml_text: &str) -> NetworkSpec {
    toml::from_str(toml_text).expect("test network parses")
}

fn world(toml_text: &str) -> World {
    World::build(&network(toml_text), 1).expect("test network builds")
}

fn range(w: &World, o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    let d = Vector3::from(d).normalize();
    w.cast(&Vector3::from(o), &d, 500.0).map(|h| h.range)
}

fn field_of(err: &anyhow::Error) -> String {
    err.downcast_ref::<SpecError>()
        .map(|e| e.field.clone())
        .unwrap_or_else(|| panic!("not a SpecError: {err:#}"))
}

/// 100 m straight rectangular roadway along East, 5 m × 4 m, no relief.
const STRAIGHT: &str = r#"
[[roadways]]
name = "main"
points = [[0, 0, 0], [100, 0, 0]]
section = { shape = "rectangle", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }
"#;

#[test]
fn rays_from_the_centre_hit_walls_roof_floor_and_cap_at_analytic_ranges() {
    let w = world(STRAIGHT);
    let o = [30.0, 0.0, 2.0];
    let tol = 1e-3;
    assert!(
        (range(&w, o, [0.0, 1.0, 0.0]).unwrap() - 2.5).abs() < tol,
        "left wall"
    );
    assert!(
        (range(&w, o, [0.0, -1.0, 0.0]).unwrap() - 2.5).abs() < tol,
        "right wall"
    );
    assert!(
        (range(&w, o, [0.0, 0.0, 1.0]).unwrap() - 2.0).abs() < tol,
        "roof"
    );
    assert!(
        (range(&w, o, [0.0, 0.0, -1.0]).unwrap() - 2.0).abs() < tol,
        "floor"
    );
    assert!(
        (range(&w, o, [1.0, 0.0, 0.0]).unwrap() - 70.0).abs() < tol,
        "far dead end"
    );
    assert!(
        (range(&w, o, [-1.0, 0.0, 0.0]).unwrap() - 30.0).abs() < tol,
        "near dead end"
    );
    // Oblique: towards the upper-left edge region, hits the wall at y = 2.5 first.
    let r = range(&w, o, [1.0, 1.0, 0.5]).unwrap();
    let d = Vector3::new(1.0, 1.0, 0.5).normalize();
    assert!((r - 2.5 / d.y).abs() < tol, "oblique {r}");
    assert!(w.is_free(&Vector3::new(30.0, 2.4, 3.9)));
    assert!(!w.is_free(&Vector3::new(30.0, 2.6, 2.0)));
    assert!(!w.is_free(&Vector3::new(100.5, 0.0, 2.0)));
}

#[test]
fn relief_moves_walls_by_at_most_its_amplitude_and_is_seeded() {
    let text = STRAIGHT.replace(
        "amplitude_m = 0.0",
        "amplitude_m = 0.05, wavelength_m = 2.0",
    );
    let spec = network(&text);
    let a = World::build(&spec, 5).unwrap();
    let b = World::build(&spec, 5).unwrap();
    let c = World::build(&spec, 6).unwrap();
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    let mut differs = false;
    for i in 0..400 {
        let o = [5.0 + i as f64 * 0.2, 0.0, 2.0];
        let r = range(&a, o, [0.0, 1.0, 0.0]).unwrap();
        assert_eq!(
            r,
            range(&b, o, [0.0, 1.0, 0.0]).unwrap(),
            "same seed, same walls"
        );
        differs |= (r - range(&c, o, [0.0, 1.0, 0.0]).unwrap()).abs() > 1e-4;
        lo = lo.min(r);
        hi = hi.max(r);
    }
    assert!(lo >= 2.5 - 0.051 && hi <= 2.5 + 0.051, "range {lo}..{hi}");
    assert!(hi - lo > 0.03, "the relief is there: {lo}..{hi}");
    assert!(differs, "another seed, other walls");
}

/// Main roadway East 0..100, branch North from its centreline at e = 50 (a T-junction).
const T_JUNCTION: &str = r#"
[[roadways]]
name = "main"
points = [[0, 0, 0], [100, 0, 0]]
section = { shape = "rectangle", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }

[[roadways]]
name = "branch"
points = [[50, 0, 0], [50, 60, 0]]
section = { shape = "rectangle", width_m = 4.0, height_m = 3.5 }
relief = { amplitude_m = 0.0 }
"#;

#[test]
fn t_junction_has_no_phantom_walls() {
    let w = world(T_JUNCTION);
    let tol = 1e-3;
    // From the main roadway into the branch: through the opening to the branch's dead end.
    assert!((range(&w, [50.0, -1.0, 1.5], [0.0, 1.0, 0.0]).unwrap() - 61.0).abs() < tol);
    // Beside the opening the main wall is there.
    assert!((range(&w, [40.0, 0.0, 1.5], [0.0, 1.0, 0.0]).unwrap() - 2.5).abs() < tol);
    // Along the main roadway across the junction: no trace of the branch's start face.
    assert!((range(&w, [10.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 90.0).abs() < tol);
    // From the branch back into the main roadway: the main roadway's far (south) wall.
    assert!((range(&w, [50.0, 20.0, 1.5], [0.0, -1.0, 0.0]).unwrap() - 22.5).abs() < tol);
    // In the opening, above the branch's roof (3.5 m) but below the main roof (4 m): the
    // branch's roof is real where it is outside the main roadway (beyond y = 2.5).
    let r = range(&w, [50.0, 0.0, 3.8], [0.0, 1.0, 0.0]).unwrap();
    assert!(
        (r - 2.5).abs() < tol,
        "main wall above the branch roof: {r}"
    );
    assert!(w.is_free(&Vector3::new(50.0, 2.5, 1.0)) && w.is_free(&Vector3::new(50.0, 30.0, 1.0)));
}

#[test]
fn right_angle_turn_and_crossing() {
    let turn = world(
        r#"
[[roadways]]
name = "l"
points = [[0, 0, 0], [50, 0, 0], [50, 50, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }
"#,
    );
    let tol = 2e-3;
    // Straight on into the outer corner wall, and back from the second leg.
    assert!((range(&turn, [10.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 42.5).abs() < tol);
    assert!((range(&turn, [50.0, 10.0, 1.0], [0.0, -1.0, 0.0]).unwrap() - 12.5).abs() < tol);
    // Through the corner diagonally: no wall on the mitre plane.
    let r = range(&turn, [48.0, -1.0, 1.0], [1.0, 1.0, 0.0]).unwrap();
    assert!(
        (r - 4.5 * 2f64.sqrt()).abs() < tol,
        "hits the outer wall of leg 2 at e = 52.5: {r}"
    );

    let crossing = world(
        r#"
[[roadways]]
name = "ew"
points = [[0, 0, 0], [100, 0, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }
[[roadways]]
name = "ns"
points = [[50, -50, 0], [50, 30, 0]]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }
"#,
    );
    assert!((range(&crossing, [50.0, -20.0, 1.0], [0.0, 1.0, 0.0]).unwrap() - 50.0).abs() < tol);
    assert!((range(&crossing, [20.0, 0.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 80.0).abs() < tol);
}

#[test]
fn target_is_hit_at_its_analytic_range_and_is_retro_reflective() {
    let text = format!(
        "{STRAIGHT}\n[[targets]]\nid = 7\ncentre = [40.0, 1.0, 2.0]\n\n[[decoys]]\ncentre = [60.0, -1.0, 2.0]\nradius_m = 0.2\n"
    );
    let w = world(&text);
    let h = w
        .cast(&Vector3::new(30.0, 1.0, 2.0), &Vector3::x(), 100.0)
        .unwrap();
    assert!((h.range - 9.85).abs() < 1e-9, "{}", h.range);
    assert_eq!(h.object, HitObject::Target(7));
    assert!(h.retro && h.reflectivity == 0.9 && (h.cos_incidence - 1.0).abs() < 1e-9);
    // Off-centre by 0.1 m: range from the sphere equation.
    let h = w
        .cast(&Vector3::new(30.0, 1.1, 2.0), &Vector3::x(), 100.0)
        .unwrap();
    let expect = 10.0 - (0.15f64 * 0.15 - 0.01).sqrt();
    assert!((h.range - expect).abs() < 1e-9);
    // The decoy is there, or not, as asked.
    let o = Vector3::new(30.0, -1.0, 2.0);
    assert_eq!(
        w.cast_with(&o, &Vector3::x(), 100.0, true).unwrap().object,
        HitObject::Decoy(0)
    );
    let h = w.cast_with(&o, &Vector3::x(), 100.0, false).unwrap();
    assert_eq!(h.object, HitObject::Rock);
    assert!((h.range - 70.0).abs() < 1e-3);
    assert_eq!(w.targets().len(), 1);
    assert_eq!(w.targets()[0].id, 7);
}

#[test]
fn niche_opens_the_wall() {
    let text = format!(
        "{STRAIGHT}\n[[chambers]]\nroadway = \"main\"\nchainage_m = 50.0\nside = \"left\"\nwidth_m = 4.0\ndepth_m = 3.0\nheight_m = 2.5\nrelief = {{ amplitude_m = 0.0 }}\n"
    );
    let w = world(&text);
    let tol = 1e-3;
    assert!((range(&w, [50.0, 0.0, 1.0], [0.0, 1.0, 0.0]).unwrap() - 5.5).abs() < tol);
    assert!(
        (range(&w, [50.0, 0.0, 3.0], [0.0, 1.0, 0.0]).unwrap() - 2.5).abs() < tol,
        "above it"
    );
    assert!(
        (range(&w, [47.0, 0.0, 1.0], [0.0, 1.0, 0.0]).unwrap() - 2.5).abs() < tol,
        "beside it"
    );
    // Along the main roadway, through the niche's opening plane: nothing.
    assert!((range(&w, [10.0, 1.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 90.0).abs() < tol);
    // Inside the niche looking along it: its side wall at 2 m.
    assert!((range(&w, [50.0, 4.0, 1.0], [1.0, 0.0, 0.0]).unwrap() - 2.0).abs() < tol);
}

#[test]
fn sloped_roadway_floor_and_portal_from_the_surface() {
    let w = world(
        r#"
[[roadways]]
name = "incline"
start = [0, 0, 0]
segments = [{ length_m = 100.0, heading_deg = 0.0, slope_deg = -10.0 }]
section = { shape = "arch", width_m = 5.0, height_m = 4.0 }
relief = { amplitude_m = 0.0 }
open_start = true

[surface]
min_en = [-50, -50]
max_en = [50, 50]
height_m = 0.0
"#,
    );
    let slope = (10f64).to_radians().tan();
    let floor = w.floor_height(&Vector3::new(20.0, 0.0, -2.0)).unwrap();
    assert!((floor + 20.0 * slope).abs() < 1e-9, "{floor}");
    assert_eq!(
        w.floor_height(&Vector3::new(20.0, 0.0, 1.0)),
        Some(0.0),
        "the ground above"
    );
    assert_eq!(w.floor_height(&Vector3::new(-20.0, 0.0, 1.0)), Some(0.0));
    let deep = w.floor_height(&Vector3::new(80.0, 0.0, 1.0)).unwrap();
    assert!((deep + 80.0 * slope).abs() < 1e-9, "{deep}");
    assert_eq!(w.floor_height(&Vector3::new(80.0, 40.0, 1.0)), None);
    // On the surface, straight down: the ground.
    assert!((range(&w, [-20.0, 0.0, 5.0], [0.0, 0.0, -1.0]).unwrap() - 5.0).abs() < 1e-3);
    // Above the portal, straight down: through the ground into the roadway, onto its floor.
    let r = range(&w, [20.0, 0.0, 1.0], [0.0, 0.0, -1.0]).unwrap();
    assert!((r - (1.0 + 20.0 * slope)).abs() < 1e-3, "{r}");
    // Out of the portal looking up the ramp: open sky (the tube's roof above ground is gone).
    assert!(range(&w, [10.0, 0.0, -10.0 * slope + 1.0], [-1.0, 0.0, 0.6]).is_none());
    // Deeper in, the same look meets the roof underground.
    assert!(range(&w, [30.0, 0.0, -30.0 * slope + 1.0], [-1.0, 0.0, 0.6]).is_some());
    assert!(w.is_free(&Vector3::new(-10.0, 10.0, 3.0)));
}

#[test]
fn validation_errors_name_the_field() {
    let cases = [
        (
            STRAIGHT.replace("width_m = 5.0", "width_m = 0.0"),
            "network.roadways[0].section.width_m",
        ),
        (
            STRAIGHT.replace("[[0, 0, 0], [100, 0, 0]]", "[[0, 0, 0]]"),
            "network.roadways[0].points",
        ),
        (
            format!("{STRAIGHT}\n[[targets]]\nid = 1\ncentre = [40.0, 2.45, 2.0]\n"),
            "network.targets[0].centre",
        ),
        (
            format!("{STRAIGHT}\n[[targets]]\nid = 1\ncentre = [40.0, 20.0, 2.0]\n"),
            "network.targets[0].centre",
        ),
        (
            STRAIGHT.replace(
                "[[0, 0, 0], [100, 0, 0]]",
                "[[0, 0, 0], [100, 0, 0], [0, 1, 0]]",
            ),
            "network.roadways[0].points[1]",
        ),
        (
            format!(
                "{STRAIGHT}\n[[chambers]]\nroadway = \"nope\"\nchainage_m = 5.0\nside = \"left\"\nwidth_m = 2.0\ndepth_m = 2.0\nheight_m = 2.0\n"
            ),
            "network.chambers[0].roadway",
        ),
    ];
    for (text, field) in cases {
        let err = World::build(&network(&text), 0).err().expect("must fail");
        assert_eq!(field_of(&err), field, "{err:#}");
        assert!(format!("{err:#}").contains(field));
    }
    // Unknown keys and models are serde errors that carry the key's name.
    let err = toml::from_str::<NetworkSpec>(&STRAIGHT.replace("width_m", "widht_m")).unwrap_err();
    assert!(err.to_string().contains("widht_m"), "{err}");
    let err =
        toml::from_str::<NetworkSpec>(&STRAIGHT.replace("\"rectangle\"", "\"oval\"")).unwrap_err();
    assert!(err.to_string().contains("oval"), "{err}");
}
