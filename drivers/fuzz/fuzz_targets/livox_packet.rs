#![no_main]
//! Livox sample packets (points, IMU) → time-window assembler, CRC checked and not.
use libfuzzer_sys::fuzz_target;
use minenav_drivers::livox::LivoxAssembler;

// Packets are separated by their own length field where it fits, else the rest.
fuzz_target!(|data: &[u8]| {
    for verify in [false, true] {
        let mut a = LivoxAssembler::new(1_000_000, verify);
        let mut rest = data;
        while !rest.is_empty() {
            let n = if rest.len() >= 3 {
                (u16::from_le_bytes([rest[1], rest[2]]) as usize).clamp(1, rest.len())
            } else {
                rest.len()
            };
            a.push(&rest[..n], 0);
            rest = &rest[n..];
        }
        a.flush();
        while a.next_frame().is_some() {}
        while a.next_imu().is_some() {}
    }
});
