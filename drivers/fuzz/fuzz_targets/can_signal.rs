#![no_main]
use libfuzzer_sys::fuzz_target;
use minenav_drivers::can::signal::{ByteOrder, Signal};
use minenav_drivers::can::wheels::{Counter, WheelDecoder};

// The first 5 bytes choose a layout, the rest are frames of up to 64 bytes.
fuzz_target!(|data: &[u8]| {
    if data.len() < 5 {
        return;
    }
    let s = Signal {
        can_id: 0x42,
        extended: false,
        start_bit: u16::from_le_bytes([data[0], data[1]]) % 600,
        bit_length: data[2] % 70,
        byte_order: if data[3] & 1 == 0 {
            ByteOrder::Little
        } else {
            ByteOrder::Big
        },
        signed: data[3] & 2 != 0,
        scale: 1.0,
        offset: 0.0,
    };
    if s.validate().is_err() {
        return;
    }
    let wrap = u64::from(data[4]).max(2).min(if s.bit_length >= 64 {
        u64::MAX
    } else {
        1 << s.bit_length
    });
    let c = Counter {
        signal: s.clone(),
        wrap,
    };
    let mut w = WheelDecoder::new([c.clone(), c]);
    for frame in data[5..].chunks(64) {
        if let Some(raw) = s.raw(frame) {
            let mut copy = frame.to_vec();
            s.put_raw(&mut copy, raw);
            assert_eq!(s.raw(&copy), Some(raw), "put_raw inverts raw");
        }
        let _ = w.data_frame(0x42, false, frame);
        w.error_frame(u32::from(frame.first().copied().unwrap_or(0)) << 2);
    }
});
