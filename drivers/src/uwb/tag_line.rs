//! The line protocol of a target's tag broadcast, as the vehicle's UWB receiver forwards it
//! over its UART. Specification (also in `README.md` beside this file):
//!
//! ```text
//! $MNTAG,<id>,<lat>,<lon>,<h>,<rssi>*<CS>\r\n
//! ```
//!
//! * `id`: the tag's identity, decimal u32.
//! * `lat`, `lon`: WGS-84 geodetic latitude and longitude in decimal degrees, `-` for south and
//!   west, up to 9 decimals (1e-9° ≈ 0.1 mm); lat in [−90, 90], lon in [−180, 180].
//! * `h`: height above the WGS-84 ellipsoid, m, up to 3 decimals.
//! * `rssi`: received signal strength of the broadcast, dBm (negative), 1 decimal.
//! * `CS`: NMEA 0183 checksum, two upper-case hex digits, XOR of every byte between `$` and `*`.
//! * At most 96 bytes per line including CR LF. Anything else on the line is an error.
//!
//! Example: `$MNTAG,17,-33.868820123,151.209295456,12.345,-78.5*4B`.

use crate::clock::{ClockConfig, ClockMap};
use crate::health::{Health, HealthSnapshot};
use crate::serial::{Chunk, LineFramer, StreamDecoder, nmea_checksum};
use crate::source::{Stamped, TargetBeacon};
use std::collections::VecDeque;
use std::fmt::Write as _;
use std::sync::Arc;

pub const MAX_LINE: usize = 96;
const TAG: &[u8] = b"$MNTAG,";

#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TagLineError {
    #[error("not a $MNTAG line")]
    NotATagLine,
    #[error("checksum mismatch: line says {sent:02X}, bytes give {computed:02X}")]
    Checksum { sent: u8, computed: u8 },
    #[error("field {0} is missing or malformed")]
    Field(&'static str),
    #[error("field {0} is out of range")]
    Range(&'static str),
}

fn hex(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

/// Decodes one line (from `$`, CR LF already removed or not).
pub fn decode(line: &[u8]) -> Result<TargetBeacon, TagLineError> {
    let line = line.strip_suffix(b"\n").unwrap_or(line);
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if !line.starts_with(TAG) {
        return Err(TagLineError::NotATagLine);
    }
    let star = line
        .iter()
        .rposition(|&b| b == b'*')
        .ok_or(TagLineError::Field("checksum"))?;
    let cs = &line[star + 1..];
    let sent = match cs {
        [h, l] => match (hex(*h), hex(*l)) {
            (Some(h), Some(l)) => h << 4 | l,
            _ => return Err(TagLineError::Field("checksum")),
        },
        _ => return Err(TagLineError::Field("checksum")),
    };
    let body = &line[1..star];
    let computed = nmea_checksum(body);
    if sent != computed {
        return Err(TagLineError::Checksum { sent, computed });
    }
    let text =
        std::str::from_utf8(&line[TAG.len()..star]).map_err(|_| TagLineError::Field("id"))?;
    let mut f = text.split(',');
    let mut field = |name: &'static str| {
        f.next()
            .filter(|s| !s.is_empty())
            .ok_or(TagLineError::Field(name))
    };
    let id: u32 = field("id")?
        .parse()
        .map_err(|_| TagLineError::Field("id"))?;
    let num = |s: &str, name: &'static str| -> Result<f64, TagLineError> {
        // Plain decimals only: Rust's parser would also take "inf", "NaN" and exponents.
        if !s
            .bytes()
            .all(|b| b.is_ascii_digit() || b == b'.' || b == b'-')
        {
            return Err(TagLineError::Field(name));
        }
        s.parse::<f64>().map_err(|_| TagLineError::Field(name))
    };
    let lat = num(field("lat")?, "lat")?;
    let lon = num(field("lon")?, "lon")?;
    let h = num(field("h")?, "h")?;
    let rssi = num(field("rssi")?, "rssi")?;
    if f.next().is_some() {
        return Err(TagLineError::Field("end of line"));
    }
    if !(-90.0..=90.0).contains(&lat) {
        return Err(TagLineError::Range("lat"));
    }
    if !(-180.0..=180.0).contains(&lon) {
        return Err(TagLineError::Range("lon"));
    }
    if !(-11_000.0..=10_000.0).contains(&h) {
        return Err(TagLineError::Range("h"));
    }
    if !(-200.0..=30.0).contains(&rssi) {
        return Err(TagLineError::Range("rssi"));
    }
    Ok(TargetBeacon {
        id,
        latitude_deg: lat,
        longitude_deg: lon,
        height_m: h,
        rssi_dbm: rssi as f32,
    })
}

/// Writes the line for `b` (with CR LF) into `out`.
pub fn encode(b: &TargetBeacon, out: &mut String) {
    out.clear();
    let _ = write!(
        out,
        "$MNTAG,{},{:.9},{:.9},{:.3},{:.1}",
        b.id, b.latitude_deg, b.longitude_deg, b.height_m, b.rssi_dbm
    );
    let cs = nmea_checksum(&out.as_bytes()[1..]);
    let _ = write!(out, "*{cs:02X}\r\n");
}

/// A stream of tag lines → [`TargetBeacon`]s stamped with their arrival (tags have no clock).
pub struct TagLineDecoder {
    framer: LineFramer,
    clock: ClockMap,
    health: Arc<Health>,
}

impl TagLineDecoder {
    pub fn new(clock: ClockConfig) -> anyhow::Result<Self> {
        Ok(Self {
            framer: LineFramer::new(MAX_LINE),
            clock: ClockMap::new(clock)?,
            health: Arc::new(Health::new()),
        })
    }
}

impl StreamDecoder for TagLineDecoder {
    type Item = TargetBeacon;

    fn push(&mut self, bytes: &[u8], rx: Chunk, out: &mut VecDeque<Stamped<TargetBeacon>>) {
        let mut tally = HealthSnapshot::default();
        let t_ns = self.clock.map_arrival(rx.host_rx_ns).host_ns;
        self.framer
            .feed(bytes, &mut tally, |line, tally| match decode(line) {
                Ok(value) => {
                    tally.frames_good += 1;
                    out.push_back(Stamped { t_ns, value });
                }
                Err(TagLineError::Checksum { .. }) => tally.bad_crc += 1,
                Err(_) => tally.bad_frame += 1,
            });
        self.health.add(&tally);
    }

    fn health(&self) -> &Arc<Health> {
        &self.health
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_line_decodes_and_round_trips() {
        let b = TargetBeacon {
            id: 17,
            latitude_deg: -33.868820123,
            longitude_deg: 151.209295456,
            height_m: 12.345,
            rssi_dbm: -78.5,
        };
        let mut s = String::new();
        encode(&b, &mut s);
        assert_eq!(
            s,
            "$MNTAG,17,-33.868820123,151.209295456,12.345,-78.5*4B\r\n"
        );
        assert_eq!(decode(s.as_bytes()), Ok(b));
    }

    #[test]
    fn errors_name_what_is_wrong() {
        let good = b"$MNTAG,17,-33.868820123,151.209295456,12.345,-78.5*4B";
        let mut bad = good.to_vec();
        bad[8] = b'8';
        assert!(matches!(decode(&bad), Err(TagLineError::Checksum { .. })));
        assert_eq!(decode(b"$GPGGA,1*00"), Err(TagLineError::NotATagLine));
        let mut s = String::from("$MNTAG,1,91.0,0.0,0.0,-50.0");
        let cs = nmea_checksum(&s.as_bytes()[1..]);
        s.push_str(&format!("*{cs:02X}"));
        assert_eq!(decode(s.as_bytes()), Err(TagLineError::Range("lat")));
        let mut s = String::from("$MNTAG,1,NaN,0.0,0.0,-50.0");
        let cs = nmea_checksum(&s.as_bytes()[1..]);
        s.push_str(&format!("*{cs:02X}"));
        assert_eq!(decode(s.as_bytes()), Err(TagLineError::Field("lat")));
    }
}
