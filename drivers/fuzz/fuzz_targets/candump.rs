#![no_main]
use libfuzzer_sys::fuzz_target;
use minenav_drivers::can::CandumpSource;
use minenav_drivers::can::signal::{ByteOrder, Signal};
use minenav_drivers::can::wheels::{Counter, WheelDecoder};
use minenav_drivers::clock::{ClockConfig, ClockMap};
use minenav_drivers::source::{Next, Source};

fuzz_target!(|data: &[u8]| {
    let s = Signal {
        can_id: 0x123,
        extended: false,
        start_bit: 7,
        bit_length: 16,
        byte_order: ByteOrder::Big,
        signed: false,
        scale: 1.0,
        offset: 0.0,
    };
    let c = Counter {
        signal: s,
        wrap: 65_536,
    };
    let Ok(clock) = ClockMap::new(ClockConfig::default()) else {
        return;
    };
    let mut src = CandumpSource::from_reader(data, WheelDecoder::new([c.clone(), c]), clock);
    for _ in 0..10_000 {
        match src.next() {
            Ok(Next::End) | Err(_) => break,
            Ok(_) => {}
        }
    }
});
