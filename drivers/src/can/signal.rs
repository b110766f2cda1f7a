//! Where a number sits in a CAN frame: the DBC convention, so a layout from the config file and
//! one from a DBC file mean the same thing.
//!
//! * Little-endian ("Intel", DBC `@1`): `start_bit` is the signal's least significant bit,
//!   counted `byte · 8 + bit` (bit 0 = LSB of byte 0); the signal runs upward from there.
//! * Big-endian ("Motorola", DBC `@0`): `start_bit` is the signal's *most* significant bit in
//!   the same numbering; the signal runs down to bit 0 of that byte, then on from bit 7 of the
//!   next byte.
//!
//! physical = raw · scale + offset, raw sign-extended from `bit_length` bits when signed.

use anyhow::{Result, bail, ensure};
use serde::Deserialize;

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ByteOrder {
    Little,
    Big,
}

/// A validated signal layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Signal {
    /// Frame id (11- or 29-bit, without flags).
    pub can_id: u32,
    pub extended: bool,
    pub start_bit: u16,
    pub bit_length: u8,
    pub byte_order: ByteOrder,
    pub signed: bool,
    pub scale: f64,
    pub offset: f64,
}

fn bit(data: &[u8], pos: u16) -> Option<u64> {
    let byte = *data.get(usize::from(pos / 8))?;
    Some(u64::from((byte >> (pos % 8)) & 1))
}

impl Signal {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            (1..=64).contains(&self.bit_length),
            "bit_length must be 1..=64, got {}",
            self.bit_length
        );
        let max_id = if self.extended { 0x1FFF_FFFF } else { 0x7FF };
        ensure!(
            self.can_id <= max_id,
            "id {:#x} does not fit a {} frame id",
            self.can_id,
            if self.extended { "29-bit" } else { "11-bit" }
        );
        ensure!(
            self.scale.is_finite() && self.scale != 0.0 && self.offset.is_finite(),
            "scale must be finite and non-zero, offset finite"
        );
        ensure!(
            self.start_bit < 512,
            "start_bit must be < 512, got {}",
            self.start_bit
        );
        // Every bit must lie inside a 64-byte (CAN FD) frame.
        match self.positions().max() {
            Some(p) if p < 512 => Ok(()),
            _ => bail!(
                "a {}-bit {:?}-endian signal starting at bit {} runs outside a 64-byte frame",
                self.bit_length,
                self.byte_order,
                self.start_bit
            ),
        }
    }

    /// Bit positions from the signal's MSB to its LSB.
    fn positions(&self) -> impl Iterator<Item = u16> + '_ {
        let n = u16::from(self.bit_length);
        let start = self.start_bit;
        let mut pos = start;
        (0..n).map(move |k| match self.byte_order {
            ByteOrder::Little => start.wrapping_add(n - 1 - k),
            ByteOrder::Big => {
                let here = pos;
                pos = if pos.is_multiple_of(8) {
                    pos.wrapping_add(15)
                } else {
                    pos - 1
                };
                here
            }
        })
    }

    /// The raw integer, or `None` when the frame is too short to hold it.
    pub fn raw(&self, data: &[u8]) -> Option<i64> {
        let mut v: u64 = 0;
        for p in self.positions() {
            v = (v << 1) | bit(data, p)?;
        }
        let n = u32::from(self.bit_length);
        if self.signed && n < 64 && (v >> (n - 1)) & 1 == 1 {
            v |= !0u64 << n; // sign-extend
        }
        Some(v as i64)
    }

    pub fn physical(&self, data: &[u8]) -> Option<f64> {
        self.raw(data).map(|r| r as f64 * self.scale + self.offset)
    }

    /// Writes `raw` into `data` (the encoder, for tests and the simulator).
    pub fn put_raw(&self, data: &mut [u8], raw: i64) {
        let n = u32::from(self.bit_length);
        let v = raw as u64;
        for (k, p) in self.positions().enumerate() {
            let b = (v >> (n - 1 - k as u32)) & 1;
            if let Some(byte) = data.get_mut(usize::from(p / 8)) {
                *byte = (*byte & !(1 << (p % 8))) | ((b as u8) << (p % 8));
            }
        }
    }

    /// From a DBC file's signal.
    pub fn from_dbc(msg: &can_dbc::Message, sig: &can_dbc::Signal) -> Result<Self> {
        let (can_id, extended) = match msg.id {
            can_dbc::MessageId::Standard(id) => (u32::from(id), false),
            can_dbc::MessageId::Extended(id) => (id, true),
        };
        let s = Signal {
            can_id,
            extended,
            start_bit: u16::try_from(sig.start_bit)?,
            bit_length: u8::try_from(sig.size)?,
            byte_order: match sig.byte_order {
                can_dbc::ByteOrder::LittleEndian => ByteOrder::Little,
                can_dbc::ByteOrder::BigEndian => ByteOrder::Big,
            },
            signed: matches!(sig.value_type, can_dbc::ValueType::Signed),
            scale: sig.factor,
            offset: sig.offset,
        };
        s.validate()?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sig(start_bit: u16, bit_length: u8, byte_order: ByteOrder, signed: bool) -> Signal {
        Signal {
            can_id: 0x123,
            extended: false,
            start_bit,
            bit_length,
            byte_order,
            signed,
            scale: 1.0,
            offset: 0.0,
        }
    }

    #[test]
    fn little_and_big_endian_as_dbc_defines_them() {
        let data = [0x34, 0x12, 0xFE, 0xFF, 0x80, 0x01, 0x00, 0x00];
        // Intel u16 in bytes 0-1.
        assert_eq!(
            sig(0, 16, ByteOrder::Little, false).raw(&data),
            Some(0x1234)
        );
        // Intel i16 in bytes 2-3: 0xFFFE = -2.
        assert_eq!(sig(16, 16, ByteOrder::Little, true).raw(&data), Some(-2));
        // Motorola u16 with MSB at bit 39 (byte 4 bit 7): bytes 4,5 = 0x8001.
        assert_eq!(sig(39, 16, ByteOrder::Big, false).raw(&data), Some(0x8001));
        // Motorola 12 bits from bit 7: byte0 all 8 bits then top 4 of byte 1 (bits 15..12).
        assert_eq!(sig(7, 12, ByteOrder::Big, false).raw(&data), Some(0x341));
        // A 4-bit Intel field in the middle of a byte.
        assert_eq!(sig(12, 4, ByteOrder::Little, false).raw(&data), Some(0x1));
        // Too short a frame.
        assert_eq!(sig(56, 16, ByteOrder::Little, false).raw(&data), None);
    }

    #[test]
    fn put_raw_inverts_raw() {
        for (s, v) in [
            (sig(3, 21, ByteOrder::Little, true), -123_456i64),
            (sig(13, 21, ByteOrder::Big, false), 0x1A_BCDE),
            (sig(0, 64, ByteOrder::Little, true), i64::MIN + 7),
        ] {
            s.validate().expect("valid layout");
            let mut data = [0xA5u8; 8];
            s.put_raw(&mut data, v);
            assert_eq!(s.raw(&data), Some(v), "{s:?}");
        }
        assert!(sig(60, 16, ByteOrder::Big, false).validate().is_ok());
        assert!(sig(511, 2, ByteOrder::Little, false).validate().is_err());
    }
}
