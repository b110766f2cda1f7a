//! GNSS receivers speaking NMEA 0183 (surface only): GGA, RMC, GLL, GSA, GST, ZDA merged into
//! one fix per epoch. `epoch.rs` holds the merge rules (they agree with gpsd on real receiver
//! logs), `stream.rs` the line framing, epoch grouping and time stamps.

pub mod epoch;
pub mod stream;

pub use epoch::{NmeaState, Sentence, SentenceError};
pub use stream::{GnssConfig, NmeaDecoder};
