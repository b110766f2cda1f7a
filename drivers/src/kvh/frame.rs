//! KVH 1750 / 1775 normal-mode binary messages: pure byte layout, decode and encode.
//!
//! From the 1775 IMU ICD (KVH 56-0298), tables 5-1 to 5-9. Big-endian, MSB first:
//!
//! | bytes (0-based) | format A (36 B)            | format B (40 B)              |
//! |-----------------|----------------------------|------------------------------|
//! | 0–3             | header FE 81 FF 55         | header FE 81 FF 56           |
//! | 4–15            | rotation x y z, f32        | rotation x y z, f32          |
//! | 16–27           | linear x y z, f32          | linear x y z, f32            |
//! | 28–31           | –                          | timestamp, u32 µs            |
//! | 28 / 32         | status (bits 0–2 gyro x y z valid, 4–6 accel x y z valid, 3 and 7 always 0) |
//! | 29 / 33         | sequence, u8, 0–127 then 0 |                              |
//! | 30–31 / 34–35   | temperature, i16 (unit per `=TEMPUNITS`)                  |
//! | 32–35 / 36–39   | CRC-32/MPEG-2 (poly 04C11DB7, init FFFFFFFF, no reflection, xorout 0) over all preceding bytes |
//!
//! Rotation is rate or delta angle, radians or degrees; linear is acceleration in g or delta
//! velocity (`=ROTFMT`, `=ROTUNITS`, `=LINFMT`, `=LINUNITS`): the numbers here are raw and
//! `stream.rs` applies the configured units.

use crc::{CRC_32_MPEG_2, Crc};

pub const HEADER_A: [u8; 4] = [0xFE, 0x81, 0xFF, 0x55];
pub const HEADER_B: [u8; 4] = [0xFE, 0x81, 0xFF, 0x56];
pub const LEN_A: usize = 36;
pub const LEN_B: usize = 40;
/// The longest message, for buffers.
pub const MAX_LEN: usize = LEN_B;

const CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_MPEG_2);

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    A,
    B,
}

impl Format {
    pub fn message_len(self) -> usize {
        match self {
            Format::A => LEN_A,
            Format::B => LEN_B,
        }
    }
    pub fn header(self) -> [u8; 4] {
        match self {
            Format::A => HEADER_A,
            Format::B => HEADER_B,
        }
    }
    /// The format a 4-byte header announces.
    pub fn from_header(h: &[u8]) -> Option<Format> {
        if h.len() < 4 || h[..3] != HEADER_A[..3] {
            return None;
        }
        match h[3] {
            0x55 => Some(Format::A),
            0x56 => Some(Format::B),
            _ => None,
        }
    }
}

/// One message with its raw numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub format: Format,
    pub rotation: [f32; 3],
    pub linear: [f32; 3],
    /// Format B only.
    pub timestamp_us: Option<u32>,
    pub status: u8,
    pub sequence: u8,
    pub temperature_raw: i16,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("need {need} bytes, have {have}")]
    TooShort { need: usize, have: usize },
    #[error("no KVH header")]
    BadHeader,
    #[error("CRC mismatch: message says {sent:08x}, bytes give {computed:08x}")]
    BadCrc { sent: u32, computed: u32 },
}

fn be_u32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn be_f32x3(b: &[u8], at: usize) -> [f32; 3] {
    [
        f32::from_bits(be_u32(b, at)),
        f32::from_bits(be_u32(b, at + 4)),
        f32::from_bits(be_u32(b, at + 8)),
    ]
}

/// Decodes the message that starts at `b[0]`. Checks header and CRC, nothing else (the
/// sequence range and the reserved status bits are the stream's business).
pub fn decode(b: &[u8]) -> Result<Frame, FrameError> {
    let format = Format::from_header(b).ok_or(if b.len() < 4 {
        FrameError::TooShort {
            need: 4,
            have: b.len(),
        }
    } else {
        FrameError::BadHeader
    })?;
    let n = format.message_len();
    if b.len() < n {
        return Err(FrameError::TooShort {
            need: n,
            have: b.len(),
        });
    }
    let sent = be_u32(b, n - 4);
    let computed = CRC.checksum(&b[..n - 4]);
    if sent != computed {
        return Err(FrameError::BadCrc { sent, computed });
    }
    let (timestamp_us, tail) = match format {
        Format::A => (None, 28),
        Format::B => (Some(be_u32(b, 28)), 32),
    };
    Ok(Frame {
        format,
        rotation: be_f32x3(b, 4),
        linear: be_f32x3(b, 16),
        timestamp_us,
        status: b[tail],
        sequence: b[tail + 1],
        temperature_raw: i16::from_be_bytes([b[tail + 2], b[tail + 3]]),
    })
}

/// Writes `f` into `out`, returns the message length. A format A frame ignores `timestamp_us`;
/// a format B frame without one sends 0.
pub fn encode(f: &Frame, out: &mut [u8; MAX_LEN]) -> usize {
    let n = f.format.message_len();
    out[..4].copy_from_slice(&f.format.header());
    for (i, v) in f.rotation.iter().chain(f.linear.iter()).enumerate() {
        out[4 + 4 * i..8 + 4 * i].copy_from_slice(&v.to_bits().to_be_bytes());
    }
    let tail = match f.format {
        Format::A => 28,
        Format::B => {
            out[28..32].copy_from_slice(&f.timestamp_us.unwrap_or(0).to_be_bytes());
            32
        }
    };
    out[tail] = f.status;
    out[tail + 1] = f.sequence;
    out[tail + 2..tail + 4].copy_from_slice(&f.temperature_raw.to_be_bytes());
    let crc = CRC.checksum(&out[..n - 4]);
    out[n - 4..n].copy_from_slice(&crc.to_be_bytes());
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sample format A message printed in the 1775 ICD (§5.2.1), byte for byte.
    const ICD_SAMPLE: [u8; 36] = [
        0xFE, 0x81, 0xFF, 0x55, 0x37, 0xA9, 0x6A, 0x6E, 0x38, 0x58, 0x6C, 0x1F, 0xB7, 0x5B, 0xF8,
        0x62, 0xBF, 0x80, 0x3E, 0x78, 0xBB, 0x65, 0x0D, 0x28, 0x3B, 0x0A, 0x37, 0xAC, 0x77, 0x3D,
        0x00, 0x28, 0x4B, 0xFA, 0x34, 0xD8,
    ];

    #[test]
    fn decodes_the_icd_sample() {
        let f = decode(&ICD_SAMPLE).expect("the ICD's own sample has a valid CRC");
        assert_eq!(f.format, Format::A);
        assert_eq!(f.status, 0x77, "all six sensors valid");
        assert_eq!(f.sequence, 61);
        assert_eq!(f.temperature_raw, 40);
        assert_eq!(f.timestamp_us, None);
        let expect_rot = [2.019593e-5f32, 5.159911e-5, -1.3111248e-5];
        let expect_lin = [-1.0019064f32, -0.003495047, 0.002109031];
        for i in 0..3 {
            assert!(
                (f.rotation[i] - expect_rot[i]).abs() < 1e-11,
                "{:?}",
                f.rotation
            );
            assert!((f.linear[i] - expect_lin[i]).abs() < 1e-7, "{:?}", f.linear);
        }
    }

    #[test]
    fn encode_reproduces_the_icd_sample() {
        let f = decode(&ICD_SAMPLE).expect("valid");
        let mut out = [0u8; MAX_LEN];
        let n = encode(&f, &mut out);
        assert_eq!(&out[..n], &ICD_SAMPLE[..]);
    }

    #[test]
    fn format_b_round_trip_and_crc_catches_one_bit() {
        let f = Frame {
            format: Format::B,
            rotation: [0.1, -0.2, 0.3],
            linear: [0.01, 0.02, -1.0],
            timestamp_us: Some(0xDEAD_BEEF),
            status: 0x77,
            sequence: 127,
            temperature_raw: -1234,
        };
        let mut out = [0u8; MAX_LEN];
        assert_eq!(encode(&f, &mut out), LEN_B);
        assert_eq!(decode(&out), Ok(f));
        for bit in 32..(LEN_B - 4) * 8 {
            let mut bad = out;
            bad[bit / 8] ^= 1 << (bit % 8);
            assert!(
                matches!(decode(&bad), Err(FrameError::BadCrc { .. })),
                "bit {bit}"
            );
        }
        assert!(matches!(
            decode(&out[..39]),
            Err(FrameError::TooShort { need: 40, .. })
        ));
    }
}
