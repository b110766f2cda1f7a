#![no_main]
use libfuzzer_sys::fuzz_target;
use minenav_drivers::clock::ClockConfig;
use minenav_drivers::uwb::DwmDecoder;
use minenav_drivers::uwb::dwm1001;
mod common;

fuzz_target!(|data: &[u8]| {
    if let Ok((loc, used)) = dwm1001::decode(data) {
        assert!(used <= data.len());
        let mut out = Vec::new();
        dwm1001::encode(&loc, &mut out);
        let (again, _) = dwm1001::decode(&out).expect("own encoding decodes");
        assert_eq!(again, loc);
    }
    if let Ok(mut d) = DwmDecoder::new(ClockConfig::default()) {
        common::feed_chunked(&mut d, data);
    }
});
