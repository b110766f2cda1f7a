//! The mine's survey of its targets: id → surveyed centre in G. It comes from the config's
//! `[[target]]` tables and, optionally, a CSV file (`backend.survey_file`: `id,lat,lon,h` per
//! line, WGS-84 degrees and ellipsoidal metres; `#` comments and one header line allowed). A line
//! that does not parse is an error naming it; an id given twice with different positions too.

use crate::earth::{EnuFrame, Geodetic};
use anyhow::{Result, bail};
use nalgebra::Vector3;
use std::collections::BTreeMap;

/// Surveyed target centres in G, by id.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Survey {
    positions: BTreeMap<u32, Vector3<f64>>,
}

/// Two entries for one id farther apart than this are a conflict, m.
const SAME_POINT_M: f64 = 1e-3;

impl Survey {
    pub fn get(&self, id: u32) -> Option<Vector3<f64>> {
        self.positions.get(&id).copied()
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Adds one surveyed centre; `source` names it in the error of a conflicting duplicate.
    pub fn insert(&mut self, id: u32, position: Vector3<f64>, source: &str) -> Result<()> {
        if !position.iter().all(|v| v.is_finite()) {
            bail!("{source}: target {id} has a non-finite position");
        }
        if let Some(old) = self.positions.get(&id)
            && (old - position).norm() > SAME_POINT_M
        {
            bail!(
                "{source}: target {id} is surveyed twice, {:.3} m apart",
                (old - position).norm()
            );
        }
        self.positions.insert(id, position);
        Ok(())
    }

    /// Parses the CSV text of a survey file (`name` for the errors) into `self`.
    pub fn add_csv(&mut self, text: &str, name: &str, frame: &EnuFrame) -> Result<()> {
        let mut header_allowed = true;
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let at = format!("{name}:{}", i + 1);
            if fields.len() != 4 {
                bail!(
                    "{at}: expected 4 fields `id,lat,lon,h`, found {}",
                    fields.len()
                );
            }
            let Ok(id) = fields[0].parse::<u32>() else {
                if std::mem::take(&mut header_allowed) {
                    continue; // a header line
                }
                bail!("{at}: target id {:?} is not an unsigned integer", fields[0]);
            };
            header_allowed = false;
            let num = |k: usize, what: &str| -> Result<f64> {
                match fields[k].parse::<f64>() {
                    Ok(v) if v.is_finite() => Ok(v),
                    _ => bail!("{at}: {what} {:?} is not a finite number", fields[k]),
                }
            };
            let (lat, lon, h) = (num(1, "latitude")?, num(2, "longitude")?, num(3, "height")?);
            if lat.abs() > 90.0 || lon.abs() > 180.0 {
                bail!("{at}: latitude {lat} / longitude {lon} out of range");
            }
            let p = frame.to_enu(&Geodetic::from_degrees(lat, lon, h));
            self.insert(id, p, &at)?;
        }
        Ok(())
    }

    pub fn iter(&self) -> impl Iterator<Item = (u32, Vector3<f64>)> + '_ {
        self.positions.iter().map(|(k, v)| (*k, *v))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> EnuFrame {
        EnuFrame::new(Geodetic::from_degrees(39.0, 110.3, 1200.0))
    }

    #[test]
    fn parses_a_survey_with_header_and_comments() {
        let f = frame();
        let mut s = Survey::default();
        s.add_csv(
            "id,lat,lon,h\n# control points\n1, 39.0, 110.3, 1200.0\n\n2,39.0001,110.3,1199.5 # refuge\n",
            "s.csv",
            &f,
        )
        .unwrap();
        assert_eq!(s.len(), 2);
        assert!(s.get(1).unwrap().norm() < 1e-6);
        let p2 = s.get(2).unwrap();
        assert!(
            (p2.y - 11.1).abs() < 0.1 && (p2.z + 0.5).abs() < 1e-3,
            "{p2}"
        );
    }

    #[test]
    fn a_bad_line_is_an_error_naming_it() {
        let f = frame();
        for (text, needle) in [
            ("1,39,110\n", "s.csv:1: expected 4 fields"),
            ("1,39,110,1\nx,39,110,1\n", "s.csv:2: target id"),
            ("1,39,abc,1\n", "s.csv:1: longitude"),
            ("1,95,110,1\n", "out of range"),
            ("1,39,110,1\n1,39.1,110,1\n", "surveyed twice"),
        ] {
            let err = Survey::default()
                .add_csv(text, "s.csv", &f)
                .unwrap_err()
                .to_string();
            assert!(err.contains(needle), "{text:?}: {err}");
        }
        // The same point twice is no conflict.
        let mut s = Survey::default();
        s.add_csv("1,39,110,1\n1,39,110,1\n", "s.csv", &f).unwrap();
        assert_eq!(s.len(), 1);
    }
}
