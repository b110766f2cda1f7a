//! Wheel encoders on CAN: signal layouts (config or DBC), the pure counter decoder, a candump
//! log replay source and a small SocketCAN live source, both [`crate::source::WheelSource`]s.

pub mod candump;
pub mod live;
pub mod signal;
pub mod wheels;

pub use candump::CandumpSource;
pub use live::SocketCanSource;
pub use signal::{ByteOrder, Signal};
pub use wheels::{WheelDecoder, WheelsConfig};
