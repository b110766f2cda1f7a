//! Field-by-field checks of a [`NetworkSpec`] that serde cannot express. Each error names the
//! offending key by its TOML path under `network`.

use std::collections::HashSet;

use super::section::arch_wall_height;
use super::spec::{BoxSpec, NetworkSpec, ReliefSpec, SectionShape, SectionSpec, SpecError};

type Result<T> = std::result::Result<T, SpecError>;

fn check(ok: bool, field: impl Into<String>, message: impl Into<String>) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(SpecError::new(field, message))
    }
}

fn in_range(v: f64, lo: f64, hi: f64, field: String, unit: &str) -> Result<()> {
    check(
        v.is_finite() && v >= lo && v <= hi,
        field,
        format!("{v} is out of range: allowed {lo}..={hi} {unit}"),
    )
}

fn finite3(v: &[f64; 3], field: String) -> Result<()> {
    check(
        v.iter().all(|c| c.is_finite() && c.abs() < 1e6),
        field,
        format!("{v:?}: every coordinate must be a finite number within ±1e6 m"),
    )
}

fn reflectivity(v: f64, field: String) -> Result<()> {
    in_range(v, 0.0, 1.0, field, "(fraction)")
}

fn relief(r: &ReliefSpec, mesh_step: f64, path: &str) -> Result<()> {
    in_range(r.amplitude_m, 0.0, 0.5, format!("{path}.amplitude_m"), "m")?;
    in_range(
        r.wavelength_m,
        2.0 * mesh_step,
        100.0,
        format!("{path}.wavelength_m"),
        "m (at least 2 × mesh_step_m)",
    )
}

fn section(s: &SectionSpec, path: &str) -> Result<()> {
    in_range(s.width_m, 0.5, 50.0, format!("{path}.width_m"), "m")?;
    in_range(s.height_m, 0.5, 30.0, format!("{path}.height_m"), "m")?;
    match s.shape {
        SectionShape::Arch => {
            check(
                s.top_width_m.is_none(),
                format!("{path}.top_width_m"),
                "only a trapezoid has top_width_m",
            )?;
            let wall = arch_wall_height(s);
            let rise = s.height_m - wall;
            check(
                wall.is_finite() && wall > 0.0 && rise > 0.0 && rise <= s.width_m / 2.0 + 1e-9,
                format!("{path}.wall_height_m"),
                format!(
                    "{wall} m gives an arch rise of {rise} m: need 0 < wall_height_m < height_m \
                     with a rise of at most width_m / 2 = {} m",
                    s.width_m / 2.0
                ),
            )?;
        }
        SectionShape::Rectangle => {
            check(
                s.top_width_m.is_none(),
                format!("{path}.top_width_m"),
                "only a trapezoid has top_width_m",
            )?;
            check(
                s.wall_height_m.is_none(),
                format!("{path}.wall_height_m"),
                "only an arch has wall_height_m",
            )?;
        }
        SectionShape::Trapezoid => {
            check(
                s.wall_height_m.is_none(),
                format!("{path}.wall_height_m"),
                "only an arch has wall_height_m",
            )?;
            if let Some(t) = s.top_width_m {
                check(
                    t.is_finite() && t > 0.0 && t <= 2.0 * s.width_m,
                    format!("{path}.top_width_m"),
                    format!("{t} m: need 0 < top_width_m <= 2 × width_m"),
                )?;
            }
        }
    }
    Ok(())
}

fn box_spec(b: &BoxSpec, path: &str) -> Result<()> {
    finite3(&b.base_centre, format!("{path}.base_centre"))?;
    for (k, v) in b.size_m.iter().enumerate() {
        check(
            v.is_finite() && *v > 0.0 && *v < 1000.0,
            format!("{path}.size_m"),
            format!("component {k} is {v}: every size must be > 0 and < 1000 m"),
        )?;
    }
    check(
        b.yaw_deg.is_finite(),
        format!("{path}.yaw_deg"),
        "must be finite",
    )?;
    reflectivity(b.reflectivity, format!("{path}.reflectivity"))
}

/// Largest turn at a polyline vertex, degrees: sharper bends make the mitre planes of the
/// walls nearly parallel to the walls.
pub const MAX_TURN_DEG: f64 = 135.0;

impl NetworkSpec {
    /// Checks every field on its own (ranges, shapes, references, centreline forms). Geometry
    /// that depends on several fields (buried targets, pieces too short for their bends) is
    /// checked by `World::build`.
    pub fn validate(&self) -> Result<()> {
        in_range(
            self.mesh_step_m,
            0.05,
            2.0,
            "network.mesh_step_m".into(),
            "m",
        )?;
        check(
            !self.roadways.is_empty(),
            "network.roadways",
            "at least one roadway is needed",
        )?;
        let mut names = HashSet::new();
        for (i, r) in self.roadways.iter().enumerate() {
            let path = format!("network.roadways[{i}]");
            check(
                !r.name.is_empty() && names.insert(r.name.as_str()),
                format!("{path}.name"),
                format!("{:?}: roadway names must be non-empty and unique", r.name),
            )?;
            match (&r.points, &r.start, &r.segments) {
                (Some(points), None, None) => {
                    check(
                        points.len() >= 2,
                        format!("{path}.points"),
                        format!("{} point(s): a centreline needs at least 2", points.len()),
                    )?;
                    for (k, p) in points.iter().enumerate() {
                        finite3(p, format!("{path}.points[{k}]"))?;
                    }
                }
                (None, Some(start), Some(segments)) => {
                    finite3(start, format!("{path}.start"))?;
                    check(
                        !segments.is_empty(),
                        format!("{path}.segments"),
                        "at least one segment is needed",
                    )?;
                    for (k, s) in segments.iter().enumerate() {
                        let sp = format!("{path}.segments[{k}]");
                        in_range(s.length_m, 0.01, 1e5, format!("{sp}.length_m"), "m")?;
                        check(
                            s.heading_deg.is_finite(),
                            format!("{sp}.heading_deg"),
                            "must be finite",
                        )?;
                        in_range(
                            s.slope_deg,
                            -44.9,
                            44.9,
                            format!("{sp}.slope_deg"),
                            "degrees",
                        )?;
                    }
                }
                (Some(_), _, _) => {
                    return Err(SpecError::new(
                        format!("{path}.points"),
                        "give either `points` or `start` + `segments`, not both",
                    ));
                }
                (None, None, _) | (None, _, None) => {
                    return Err(SpecError::new(
                        format!("{path}.points"),
                        "missing centreline: give `points = [[e, n, u], ...]` or `start` + \
                         `segments`",
                    ));
                }
            }
            section(&r.section, &format!("{path}.section"))?;
            relief(&r.relief, self.mesh_step_m, &format!("{path}.relief"))?;
            reflectivity(r.reflectivity, format!("{path}.reflectivity"))?;
        }
        let roadway_known = |name: &str| self.roadways.iter().any(|r| r.name == name);
        let unknown = |name: &str| {
            format!(
                "no roadway named {name:?} (known: {})",
                self.roadways
                    .iter()
                    .map(|r| r.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        for (i, c) in self.chambers.iter().enumerate() {
            let path = format!("network.chambers[{i}]");
            check(
                roadway_known(&c.roadway),
                format!("{path}.roadway"),
                unknown(&c.roadway),
            )?;
            in_range(c.chainage_m, 0.0, 1e6, format!("{path}.chainage_m"), "m")?;
            in_range(c.width_m, 0.1, 100.0, format!("{path}.width_m"), "m")?;
            in_range(c.depth_m, 0.1, 100.0, format!("{path}.depth_m"), "m")?;
            in_range(c.height_m, 0.1, 30.0, format!("{path}.height_m"), "m")?;
            relief(&c.relief, self.mesh_step_m, &format!("{path}.relief"))?;
            reflectivity(c.reflectivity, format!("{path}.reflectivity"))?;
        }
        for (i, p) in self.clutter.pipes.iter().enumerate() {
            let path = format!("network.clutter.pipes[{i}]");
            check(
                roadway_known(&p.roadway),
                format!("{path}.roadway"),
                unknown(&p.roadway),
            )?;
            in_range(p.diameter_m, 0.01, 1.0, format!("{path}.diameter_m"), "m")?;
            in_range(
                p.height_m,
                p.diameter_m / 2.0,
                30.0,
                format!("{path}.height_m"),
                "m",
            )?;
            in_range(p.wall_gap_m, 0.0, 5.0, format!("{path}.wall_gap_m"), "m")?;
            in_range(p.from_m, 0.0, 1e6, format!("{path}.from_m"), "m")?;
            if let Some(to) = p.to_m {
                check(
                    to.is_finite() && to > p.from_m,
                    format!("{path}.to_m"),
                    format!("{to}: must be greater than from_m ({})", p.from_m),
                )?;
            }
            reflectivity(p.reflectivity, format!("{path}.reflectivity"))?;
        }
        for (i, b) in self.clutter.roof_bolts.iter().enumerate() {
            let path = format!("network.clutter.roof_bolts[{i}]");
            check(
                roadway_known(&b.roadway),
                format!("{path}.roadway"),
                unknown(&b.roadway),
            )?;
            in_range(b.spacing_m, 0.3, 1000.0, format!("{path}.spacing_m"), "m")?;
            check(
                (1..=20).contains(&b.per_row),
                format!("{path}.per_row"),
                format!("{}: allowed 1..=20", b.per_row),
            )?;
            in_range(b.plate_m, 0.02, 0.5, format!("{path}.plate_m"), "m")?;
            in_range(b.standoff_m, 0.005, 0.3, format!("{path}.standoff_m"), "m")?;
            in_range(b.from_m, 0.0, 1e6, format!("{path}.from_m"), "m")?;
            if let Some(to) = b.to_m {
                check(
                    to.is_finite() && to > b.from_m,
                    format!("{path}.to_m"),
                    format!("{to}: must be greater than from_m ({})", b.from_m),
                )?;
            }
            reflectivity(b.reflectivity, format!("{path}.reflectivity"))?;
        }
        for (i, b) in self.clutter.boxes.iter().enumerate() {
            box_spec(b, &format!("network.clutter.boxes[{i}]"))?;
        }
        let mut ids = HashSet::new();
        for (i, t) in self.targets.iter().enumerate() {
            let path = format!("network.targets[{i}]");
            check(
                ids.insert(t.id),
                format!("{path}.id"),
                format!("target id {} appears twice", t.id),
            )?;
            finite3(&t.centre, format!("{path}.centre"))?;
            in_range(t.radius_m, 0.02, 2.0, format!("{path}.radius_m"), "m")?;
            reflectivity(t.reflectivity, format!("{path}.reflectivity"))?;
        }
        for (i, d) in self.decoys.iter().enumerate() {
            let path = format!("network.decoys[{i}]");
            finite3(&d.centre, format!("{path}.centre"))?;
            in_range(d.radius_m, 0.02, 2.0, format!("{path}.radius_m"), "m")?;
            reflectivity(d.reflectivity, format!("{path}.reflectivity"))?;
        }
        if let Some(s) = &self.surface {
            let path = "network.surface";
            check(
                s.min_en.iter().chain(&s.max_en).all(|v| v.is_finite())
                    && s.max_en[0] > s.min_en[0]
                    && s.max_en[1] > s.min_en[1]
                    && s.max_en[0] - s.min_en[0] <= 1e5
                    && s.max_en[1] - s.min_en[1] <= 1e5,
                format!("{path}.max_en"),
                format!(
                    "{:?}..{:?}: max_en must exceed min_en on both axes (at most 100 km)",
                    s.min_en, s.max_en
                ),
            )?;
            check(
                s.height_m.is_finite(),
                format!("{path}.height_m"),
                "must be finite",
            )?;
            reflectivity(s.reflectivity, format!("{path}.reflectivity"))?;
            for (i, b) in s.buildings.iter().enumerate() {
                box_spec(b, &format!("{path}.buildings[{i}]"))?;
            }
        }
        Ok(())
    }
}
