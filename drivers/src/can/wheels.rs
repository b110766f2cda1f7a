//! Wheel encoder counters on CAN → cumulative [`WheelTicks`].
//!
//! Each wheel's counter is a [`Signal`] (from the config or a DBC file). Counters wrap: the
//! change between two frames is taken modulo `counter_wrap` into (−wrap/2, wrap/2], so a wheel
//! turning backwards counts down and a wrap is never mistaken for a jump. A change of more
//! than half the wrap between two frames cannot be told from a wrap: at 1 ms frames and a
//! 16-bit counter that is 32 767 pulses per ms, far beyond any vehicle.
//!
//! A [`WheelTicks`] is handed on for each frame that carries a wheel counter, once both wheels
//! have been heard (the filter wants both). Error frames are counted in `device_errors` and
//! remembered (`bus_off` stays set until a frame arrives after a restart).

use super::signal::{ByteOrder, Signal};
use crate::health::Health;
use crate::source::WheelTicks;
use anyhow::{Context, Result, bail, ensure};
use serde::Deserialize;
use std::path::Path;
use std::sync::Arc;

/// A wheel counter's layout as written in the config file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SignalConfig {
    /// CAN id of the frame.
    pub id: u32,
    #[serde(default)]
    pub extended: bool,
    /// Byte holding the LSB (little-endian) or the MSB (big-endian).
    pub byte_offset: u16,
    /// Bit in that byte where the signal starts: from bit 0 upward (little-endian), from bit 7
    /// downward (big-endian). Default 0.
    #[serde(default)]
    pub bit_offset: u8,
    pub bit_length: u8,
    pub byte_order: ByteOrder,
    #[serde(default)]
    pub signed: bool,
    /// Encoder pulses per counter step. Default 1.
    #[serde(default = "one")]
    pub scale: f64,
    /// The counter's modulus; default 2^bit_length.
    pub counter_wrap: Option<u64>,
}

fn one() -> f64 {
    1.0
}

/// A wheel counter named in a DBC file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DbcSignalConfig {
    pub message: String,
    pub signal: String,
    pub counter_wrap: Option<u64>,
}

/// `[wheels]` section: either `left`/`right` layouts, or a `dbc` file with `left_dbc`/`right_dbc`.
#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct WheelsConfig {
    /// SocketCAN interface, e.g. "can0".
    #[serde(default)]
    pub interface: Option<String>,
    pub left: Option<SignalConfig>,
    pub right: Option<SignalConfig>,
    pub dbc: Option<std::path::PathBuf>,
    pub left_dbc: Option<DbcSignalConfig>,
    pub right_dbc: Option<DbcSignalConfig>,
}

/// A wheel's validated counter.
#[derive(Clone, Debug, PartialEq)]
pub struct Counter {
    pub signal: Signal,
    pub wrap: u64,
}

fn counter_from_config(name: &str, c: &SignalConfig) -> Result<Counter> {
    ensure!(
        c.bit_offset < 8,
        "wheels.{name}.bit_offset must be 0..=7, got {}",
        c.bit_offset
    );
    // A CAN FD frame has at most 64 data bytes; a larger offset would also wrap `* 8`.
    ensure!(
        c.byte_offset < 64,
        "wheels.{name}.byte_offset must be 0..=63 (a CAN FD frame has 64 bytes), got {}",
        c.byte_offset
    );
    let start_bit = match c.byte_order {
        ByteOrder::Little => c.byte_offset * 8 + u16::from(c.bit_offset),
        ByteOrder::Big => c.byte_offset * 8 + 7 - u16::from(c.bit_offset),
    };
    let signal = Signal {
        can_id: c.id,
        extended: c.extended,
        start_bit,
        bit_length: c.bit_length,
        byte_order: c.byte_order,
        signed: c.signed,
        scale: c.scale,
        offset: 0.0,
    };
    signal
        .validate()
        .with_context(|| format!("wheels.{name}"))?;
    counter(name, signal, c.counter_wrap)
}

fn counter(name: &str, signal: Signal, wrap: Option<u64>) -> Result<Counter> {
    let natural = if signal.bit_length >= 64 {
        u64::MAX
    } else {
        1u64 << signal.bit_length
    };
    let wrap = wrap.unwrap_or(natural);
    ensure!(
        wrap >= 2 && wrap <= natural,
        "wheels.{name}.counter_wrap must be 2..={natural} for a {}-bit counter, got {wrap}",
        signal.bit_length
    );
    Ok(Counter { signal, wrap })
}

fn counter_from_dbc(name: &str, dbc: &can_dbc::Dbc, c: &DbcSignalConfig) -> Result<Counter> {
    let msg = dbc
        .messages
        .iter()
        .find(|m| m.name == c.message)
        .with_context(|| {
            format!(
                "wheels.{name}_dbc: no message {:?} in the DBC file",
                c.message
            )
        })?;
    let sig = msg
        .signals
        .iter()
        .find(|s| s.name == c.signal)
        .with_context(|| {
            format!(
                "wheels.{name}_dbc: message {:?} has no signal {:?}",
                c.message, c.signal
            )
        })?;
    let mut signal = Signal::from_dbc(msg, sig).with_context(|| format!("wheels.{name}_dbc"))?;
    // A counter counts pulses: the DBC's offset would shift the cumulative sum, not the rate.
    signal.offset = 0.0;
    counter(name, signal, c.counter_wrap)
}

impl WheelsConfig {
    /// Both wheel counters, from the layouts or from the DBC file.
    pub fn counters(&self) -> Result<[Counter; 2]> {
        match (&self.left, &self.right, &self.dbc) {
            (Some(l), Some(r), None) => Ok([
                counter_from_config("left", l)?,
                counter_from_config("right", r)?,
            ]),
            (None, None, Some(path)) => {
                let (Some(l), Some(r)) = (&self.left_dbc, &self.right_dbc) else {
                    bail!(
                        "wheels.dbc is set: wheels.left_dbc and wheels.right_dbc must name the signals"
                    );
                };
                let dbc = load_dbc(path)?;
                Ok([
                    counter_from_dbc("left", &dbc, l)?,
                    counter_from_dbc("right", &dbc, r)?,
                ])
            }
            _ => bail!(
                "[wheels] needs either both `left` and `right` layouts, or `dbc` with `left_dbc` and `right_dbc`"
            ),
        }
    }
}

pub fn load_dbc(path: &Path) -> Result<can_dbc::Dbc> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading DBC file {}", path.display()))?;
    can_dbc::Dbc::try_from(text.as_str())
        .map_err(|e| anyhow::anyhow!("parsing DBC file {}: {e:?}", path.display()))
}

/// Linux `CAN_ERR_*` class bits (linux/can/error.h) that matter for reporting.
pub mod err_class {
    pub const TX_TIMEOUT: u32 = 0x001;
    pub const LOSTARB: u32 = 0x002;
    pub const CRTL: u32 = 0x004;
    pub const PROT: u32 = 0x008;
    pub const TRX: u32 = 0x010;
    pub const ACK: u32 = 0x020;
    pub const BUSOFF: u32 = 0x040;
    pub const BUSERROR: u32 = 0x080;
    pub const RESTARTED: u32 = 0x100;
}

/// The pure decoder: frames in, cumulative ticks out.
pub struct WheelDecoder {
    counters: [Counter; 2],
    last_raw: [Option<i64>; 2],
    cumulative: [i64; 2],
    health: Arc<Health>,
    bus_off: bool,
    last_error_log: Option<std::time::Instant>,
    errors_unlogged: u64,
}

impl WheelDecoder {
    pub fn new(counters: [Counter; 2]) -> Self {
        Self {
            counters,
            last_raw: [None; 2],
            cumulative: [0; 2],
            health: Arc::new(Health::new()),
            bus_off: false,
            last_error_log: None,
            errors_unlogged: 0,
        }
    }

    pub fn health(&self) -> &Arc<Health> {
        &self.health
    }

    /// True after a bus-off error frame until the controller restarts.
    pub fn bus_off(&self) -> bool {
        self.bus_off
    }

    /// One data frame. `None` when it carries no wheel counter or not both wheels are known yet.
    pub fn data_frame(&mut self, id: u32, extended: bool, data: &[u8]) -> Option<WheelTicks> {
        let mut touched = false;
        for w in 0..2 {
            let c = &self.counters[w];
            if c.signal.can_id != id || c.signal.extended != extended {
                continue;
            }
            let Some(raw) = c.signal.raw(data) else {
                self.health.add_bad_frame(1); // the frame is shorter than the layout says
                return None;
            };
            if let Some(prev) = self.last_raw[w] {
                let wrap = i128::from(c.wrap);
                let mut d = (i128::from(raw) - i128::from(prev)).rem_euclid(wrap);
                if d > wrap / 2 {
                    d -= wrap;
                }
                self.cumulative[w] = self.cumulative[w].saturating_add(d as i64);
            }
            self.last_raw[w] = Some(raw);
            touched = true;
        }
        if !touched {
            return None;
        }
        self.bus_off = false;
        self.health.add_good(1);
        if self.last_raw.iter().any(Option::is_none) {
            return None;
        }
        let ticks =
            |w: usize| (self.cumulative[w] as f64 * self.counters[w].signal.scale).round() as i64;
        Some(WheelTicks {
            left: ticks(0),
            right: ticks(1),
        })
    }

    /// One error frame, by its `CAN_ERR_*` class bits.
    pub fn error_frame(&mut self, class: u32) {
        self.health.add_device_errors(1);
        if class & err_class::BUSOFF != 0 {
            self.bus_off = true;
            tracing::error!("CAN bus-off: the controller stopped sending and receiving");
        } else if class & err_class::RESTARTED != 0 {
            self.bus_off = false;
            tracing::warn!("CAN controller restarted");
        } else {
            // A noisy bus sends thousands a second: one line per second at most, with the
            // number held back (all are counted in `device_errors`).
            let now = std::time::Instant::now();
            if self
                .last_error_log
                .is_none_or(|t| now.duration_since(t).as_secs() >= 1)
            {
                tracing::warn!(
                    class = format_args!("{class:#x}"),
                    "CAN error frame ({} more since the last message)",
                    self.errors_unlogged
                );
                self.last_error_log = Some(now);
                self.errors_unlogged = 0;
            } else {
                self.errors_unlogged += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(id: u32) -> SignalConfig {
        SignalConfig {
            id,
            extended: false,
            byte_offset: 2,
            bit_offset: 0,
            bit_length: 16,
            byte_order: ByteOrder::Big,
            signed: false,
            scale: 1.0,
            counter_wrap: None,
        }
    }

    #[test]
    fn counters_unwrap_forwards_and_backwards() {
        let wc = WheelsConfig {
            left: Some(cfg(0x101)),
            right: Some(cfg(0x102)),
            ..WheelsConfig::default()
        };
        let mut d = WheelDecoder::new(wc.counters().expect("valid"));
        let frame = |v: u16| [0, 0, (v >> 8) as u8, v as u8];
        assert_eq!(
            d.data_frame(0x101, false, &frame(65_530)),
            None,
            "right unknown yet"
        );
        let t = d.data_frame(0x102, false, &frame(10)).expect("both known");
        assert_eq!((t.left, t.right), (0, 0));
        let t = d.data_frame(0x101, false, &frame(4)).expect("ticks"); // wrapped: +10
        assert_eq!((t.left, t.right), (10, 0));
        let t = d.data_frame(0x102, false, &frame(65_534)).expect("ticks"); // backwards: −12
        assert_eq!((t.left, t.right), (10, -12));
        assert_eq!(d.data_frame(0x300, false, &[0; 8]), None, "other traffic");
        assert_eq!(d.data_frame(0x101, false, &[0; 3]), None, "too short");
        let h = d.health().snapshot();
        assert_eq!((h.frames_good, h.bad_frame), (4, 1));
        d.error_frame(err_class::BUSOFF);
        assert!(d.bus_off());
        assert_eq!(d.health().snapshot().device_errors, 1);
    }

    #[test]
    fn config_errors_name_the_key() {
        let mut bad = cfg(0x101);
        bad.bit_length = 0;
        let wc = WheelsConfig {
            left: Some(bad),
            right: Some(cfg(0x102)),
            ..WheelsConfig::default()
        };
        let e = format!("{:#}", wc.counters().expect_err("0 bits"));
        assert!(e.contains("wheels.left") && e.contains("bit_length"), "{e}");
        let mut bad = cfg(0x102);
        bad.counter_wrap = Some(1 << 20);
        let wc = WheelsConfig {
            left: Some(cfg(0x101)),
            right: Some(bad),
            ..WheelsConfig::default()
        };
        let e = format!("{:#}", wc.counters().expect_err("wrap too big"));
        assert!(e.contains("wheels.right.counter_wrap"), "{e}");
    }
}
