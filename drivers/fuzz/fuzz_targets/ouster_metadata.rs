#![no_main]
//! Sensor metadata JSON: any text is an error or a validated SensorInfo whose tables build.
use libfuzzer_sys::fuzz_target;
use minenav_drivers::ouster::{SensorInfo, XyzLut};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(info) = SensorInfo::from_json_str(text) {
        let _ = info.packets_per_frame();
        if info.columns_per_frame * info.pixels_per_column <= 1 << 16 {
            let _ = XyzLut::new(&info);
        }
    }
});
