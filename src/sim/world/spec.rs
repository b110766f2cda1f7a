//! The geometry part of a scenario file: roadways, niches, clutter, targets, decoys, surface.
//!
//! Everything is in G (East-North-Up at the scenario's geodetic origin), metres and degrees.
//! The scenario's `[network]` table deserialises into [`NetworkSpec`]; `World::build` turns it
//! into ray-castable geometry and validates what serde cannot (impossible shapes, buried
//! targets). [`NetworkSpec::validate`] does the per-field checks and names the field in
//! TOML path form (`network.roadways[2].section.width_m`), so the scenario loader can look the
//! key's span up and add the line.
//!
//! Geometry model (what a scenario author needs to know):
//! - A roadway is a polyline of **floor-centre** points. Its cross-section lies in the vertical
//!   plane across the roadway's horizontal direction: `y` measured horizontally to the left,
//!   `z` straight up from the floor. Slopes therefore shear the section, they do not tilt it
//!   (walls stay vertical, as they are cut in a real inclined roadway). At a bend the two
//!   straight pieces meet on the bisector (mitre) plane, so the walls turn with a sharp corner.
//! - Free space is the union of all roadways, niches and the surface's open air. A wall that lies
//!   inside another roadway's free space is not a surface: that is how T-junctions, right-angle
//!   turns into another roadway and crossings are made. A roadway that joins another should end
//!   (or start) on the other's centreline, at the other's floor height, with a section no taller
//!   than the other's. Ends that are not inside another roadway are closed by a rock face (dead
//!   end) unless marked open (a portal to the surface).
//! - The vehicle drives on the floor; the floor carries no relief (roads are graded).

use serde::{Deserialize, Serialize};

/// A named, validated-field error: `field` is the TOML path of the offending key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SpecError {
    /// TOML path, e.g. `network.roadways[1].section.width_m`.
    pub field: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl SpecError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        SpecError {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// The `[network]` table: all geometry of the simulated mine.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSpec {
    /// The roadways (at least one). `[[network.roadways]]`.
    pub roadways: Vec<RoadwaySpec>,
    /// Refuge chambers / niches cut into roadway walls. Default: none.
    #[serde(default)]
    pub chambers: Vec<ChamberSpec>,
    /// Sparse clutter: pipes, cables, roof bolts, boxes. Default: none.
    #[serde(default)]
    pub clutter: ClutterSpec,
    /// Spherical targets (with a UWB tag each; the tag is the motion engineer's part of the
    /// scenario, matched by `id`). Default: none.
    #[serde(default)]
    pub targets: Vec<TargetSpec>,
    /// Spurious bright sphere-like objects that are not targets (the "decoy" fault). Default: none.
    #[serde(default)]
    pub decoys: Vec<DecoySpec>,
    /// Optional surface area (flat ground, open sky, a few buildings) where the route can start
    /// with GNSS; an inclined roadway with `open_start = true` enters the ground from it.
    #[serde(default)]
    pub surface: Option<SurfaceSpec>,
    /// Mesh resolution of walls, roofs and caps, m. Smaller = finer relief, more triangles.
    /// Default 0.25 m; allowed 0.05..=2.
    #[serde(default = "default_mesh_step")]
    pub mesh_step_m: f64,
}

/// One roadway: a floor-centre polyline and a cross-section.
///
/// Give the centreline either as `points` or as `start` + `segments`, not both.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RoadwaySpec {
    /// Unique name; chambers and clutter refer to the roadway by it.
    pub name: String,
    /// Floor-centre polyline `[[e, n, u], ...]` in m (at least 2 points; `u` gives the slope).
    #[serde(default)]
    pub points: Option<Vec<[f64; 3]>>,
    /// First floor-centre point `[e, n, u]` in m, for the `segments` form.
    #[serde(default)]
    pub start: Option<[f64; 3]>,
    /// Straight pieces, each continuing from the end of the previous one.
    #[serde(default)]
    pub segments: Option<Vec<SegmentSpec>>,
    /// Cross-section shape and size.
    pub section: SectionSpec,
    /// Relief (unevenness) of walls and roof.
    #[serde(default)]
    pub relief: ReliefSpec,
    /// Diffuse reflectivity of the rock/shotcrete, 0..=1. Default 0.2.
    #[serde(default = "default_rock_reflectivity")]
    pub reflectivity: f64,
    /// No rock face at the first point (a portal to the surface, or a cut-off roadway).
    /// Default false: a dead-end face, unless that end lies inside another roadway.
    #[serde(default)]
    pub open_start: bool,
    /// No rock face at the last point. Default false.
    #[serde(default)]
    pub open_end: bool,
}

/// A straight piece of a roadway in the `segments` form.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentSpec {
    /// Horizontal length, m (> 0).
    pub length_m: f64,
    /// Horizontal direction, degrees counter-clockwise from East (ENU yaw: 0 = East,
    /// 90 = North).
    pub heading_deg: f64,
    /// Slope, degrees, positive uphill along the direction of travel (|slope| < 45).
    /// Default 0.
    #[serde(default)]
    pub slope_deg: f64,
}

/// Cross-section shapes. All are convex, symmetric about the centre line, floor at z = 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SectionShape {
    /// Vertical walls up to `wall_height_m`, then a circular arch up to `height_m`.
    Arch,
    /// Vertical walls and a flat roof at `height_m`.
    Rectangle,
    /// Floor `width_m` wide, flat roof `top_width_m` wide at `height_m`, straight sloping walls.
    Trapezoid,
}

/// A roadway cross-section.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SectionSpec {
    /// `"arch"`, `"rectangle"` or `"trapezoid"`.
    pub shape: SectionShape,
    /// Floor width, m (0.5..=50).
    pub width_m: f64,
    /// Height of the roof at the centre line above the floor, m (0.5..=30).
    pub height_m: f64,
    /// Arch only: height of the vertical walls, m. The arch rise (`height_m - wall_height_m`)
    /// must be in (0, width_m / 2]; equal to width_m / 2 is a semicircle.
    /// Default: `height_m - width_m / 2` if that is positive (semicircular arch), else a
    /// segmental arch with rise `height_m / 3`.
    #[serde(default)]
    pub wall_height_m: Option<f64>,
    /// Trapezoid only: roof width, m (0 < top_width_m <= 2 × width_m). Default 0.8 × width_m.
    #[serde(default)]
    pub top_width_m: Option<f64>,
}

/// Wall and roof relief: a smooth random displacement of the surface along its normal,
/// a sum of sinusoids in world coordinates seeded from the scenario seed. Its magnitude never
/// exceeds `amplitude_m`. The floor has none.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ReliefSpec {
    /// Largest displacement, m (0..=0.5). Default 0.05.
    #[serde(default = "default_relief_amplitude")]
    pub amplitude_m: f64,
    /// Typical wavelength of the bumps, m (>= 2 × mesh_step_m, <= 100). Default 2.0.
    #[serde(default = "default_relief_wavelength")]
    pub wavelength_m: f64,
}

impl Default for ReliefSpec {
    fn default() -> Self {
        ReliefSpec {
            amplitude_m: default_relief_amplitude(),
            wavelength_m: default_relief_wavelength(),
        }
    }
}

/// Which wall, seen facing the roadway's direction (first point to last).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

/// A refuge chamber or niche: a box-shaped room cut into a roadway wall.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ChamberSpec {
    /// Name of the roadway whose wall it is cut into.
    pub roadway: String,
    /// Horizontal distance along the roadway's centreline from its first point to the middle of
    /// the opening, m.
    pub chainage_m: f64,
    /// Which wall.
    pub side: Side,
    /// Size along the roadway, m (> 0).
    pub width_m: f64,
    /// How far it reaches beyond the roadway's wall (at floor level), m (> 0).
    pub depth_m: f64,
    /// Height of its flat roof above the roadway floor at the chainage, m (> 0; at most the
    /// roadway's centre height).
    pub height_m: f64,
    /// Relief of its walls; default the same as a roadway's.
    #[serde(default)]
    pub relief: ReliefSpec,
    /// Diffuse reflectivity, 0..=1. Default 0.2.
    #[serde(default = "default_rock_reflectivity")]
    pub reflectivity: f64,
}

/// Sparse clutter. `[network.clutter]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClutterSpec {
    /// Pipes and cables running along a wall. `[[network.clutter.pipes]]`.
    #[serde(default)]
    pub pipes: Vec<PipeSpec>,
    /// Rows of roof-bolt plates along a roadway. `[[network.clutter.roof_bolts]]`.
    #[serde(default)]
    pub roof_bolts: Vec<RoofBoltSpec>,
    /// Boxes standing on the floor (equipment, crates). `[[network.clutter.boxes]]`.
    #[serde(default)]
    pub boxes: Vec<BoxSpec>,
}

/// A pipe or cable along a wall of a roadway, following its bends and slope.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PipeSpec {
    /// Roadway name.
    pub roadway: String,
    /// Which wall.
    pub side: Side,
    /// Height of the pipe's axis above the floor, m (> diameter / 2, below the roof).
    pub height_m: f64,
    /// Outer diameter, m (0.01..=1). A cable is a thin pipe (e.g. 0.05).
    pub diameter_m: f64,
    /// Gap between the nominal wall and the pipe's surface, m (>= 0). Default 0.1 (clear of the
    /// wall relief when the relief is <= 0.1 m).
    #[serde(default = "default_pipe_gap")]
    pub wall_gap_m: f64,
    /// Where it starts, horizontal chainage along the roadway, m. Default 0.
    #[serde(default)]
    pub from_m: f64,
    /// Where it ends, m. Default: the roadway's end.
    #[serde(default)]
    pub to_m: Option<f64>,
    /// Diffuse reflectivity, 0..=1. Default 0.4.
    #[serde(default = "default_clutter_reflectivity")]
    pub reflectivity: f64,
}

/// Roof bolts: small square plates on the roof, in rows across the roadway.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RoofBoltSpec {
    /// Roadway name.
    pub roadway: String,
    /// Distance between rows along the roadway, m (>= 0.3). Default 1.0.
    #[serde(default = "default_bolt_spacing")]
    pub spacing_m: f64,
    /// Bolts per row, spread evenly across the middle 80 % of the roof (1..=20). Default 5.
    #[serde(default = "default_bolts_per_row")]
    pub per_row: u32,
    /// Side of the square plate, m (0.02..=0.5). Default 0.15.
    #[serde(default = "default_bolt_plate")]
    pub plate_m: f64,
    /// How far the plate and nut stand off the roof, m (0.005..=0.3). Default 0.05.
    #[serde(default = "default_bolt_standoff")]
    pub standoff_m: f64,
    /// Chainage of the first row, m. Default 0.5.
    #[serde(default = "default_bolt_from")]
    pub from_m: f64,
    /// Chainage after which no more rows, m. Default: the roadway's end.
    #[serde(default)]
    pub to_m: Option<f64>,
    /// Diffuse reflectivity, 0..=1. Default 0.5 (steel plates).
    #[serde(default = "default_bolt_reflectivity")]
    pub reflectivity: f64,
}

/// A box (equipment, crate, or on the surface a building) standing on its base.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// Centre of the base `[e, n, u]`, m.
    pub base_centre: [f64; 3],
    /// Size `[length, width, height]`, m (each > 0); length is along `yaw_deg`.
    pub size_m: [f64; 3],
    /// Rotation about Up, degrees counter-clockwise from East. Default 0.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Diffuse reflectivity, 0..=1. Default 0.4.
    #[serde(default = "default_clutter_reflectivity")]
    pub reflectivity: f64,
}

/// A spherical target (300 mm diameter by default), retro-reflective.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// Target id, as its UWB tag broadcasts it (unique).
    pub id: u32,
    /// True centre `[e, n, u]`, m. Must be in free space, clear of walls by its radius plus
    /// the wall relief amplitude.
    pub centre: [f64; 3],
    /// Radius, m (0.02..=2). Default 0.15.
    #[serde(default = "default_target_radius")]
    pub radius_m: f64,
    /// Reflectivity, 0..=1. Default 0.9. Targets are retro-reflective: their returns do not
    /// dim with the angle of incidence (see `lidar.rs`, intensity model).
    #[serde(default = "default_target_reflectivity")]
    pub reflectivity: f64,
}

/// A decoy: a bright sphere that is not a target (no tag). Geometry only; whether it is visible
/// at a given time is chosen per scan (`lidar::ScanOptions::decoys`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DecoySpec {
    /// Centre `[e, n, u]`, m; in free space like a target.
    pub centre: [f64; 3],
    /// Radius, m (0.02..=2). Default 0.15 (the hardest case: same size as a target).
    #[serde(default = "default_target_radius")]
    pub radius_m: f64,
    /// Reflectivity, 0..=1. Default 0.9.
    #[serde(default = "default_target_reflectivity")]
    pub reflectivity: f64,
}

/// A flat surface area: ground plane + open sky above it.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceSpec {
    /// South-west corner `[e, n]` of the ground rectangle, m.
    pub min_en: [f64; 2],
    /// North-east corner `[e, n]`, m (each > min).
    pub max_en: [f64; 2],
    /// Height of the ground, m (the `u` of an inclined roadway's open start should equal it).
    pub height_m: f64,
    /// Diffuse reflectivity of the ground, 0..=1. Default 0.3.
    #[serde(default = "default_ground_reflectivity")]
    pub reflectivity: f64,
    /// Buildings standing on the ground. Default none.
    #[serde(default)]
    pub buildings: Vec<BoxSpec>,
}

fn default_mesh_step() -> f64 {
    0.25
}
fn default_rock_reflectivity() -> f64 {
    0.2
}
fn default_relief_amplitude() -> f64 {
    0.05
}
fn default_relief_wavelength() -> f64 {
    2.0
}
fn default_pipe_gap() -> f64 {
    0.1
}
fn default_clutter_reflectivity() -> f64 {
    0.4
}
fn default_bolt_spacing() -> f64 {
    1.0
}
fn default_bolts_per_row() -> u32 {
    5
}
fn default_bolt_plate() -> f64 {
    0.15
}
fn default_bolt_standoff() -> f64 {
    0.05
}
fn default_bolt_from() -> f64 {
    0.5
}
fn default_bolt_reflectivity() -> f64 {
    0.5
}
fn default_target_radius() -> f64 {
    0.15
}
fn default_target_reflectivity() -> f64 {
    0.9
}
fn default_ground_reflectivity() -> f64 {
    0.3
}
