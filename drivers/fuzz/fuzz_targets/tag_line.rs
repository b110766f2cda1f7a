#![no_main]
use libfuzzer_sys::fuzz_target;
use minenav_drivers::clock::ClockConfig;
use minenav_drivers::uwb::TagLineDecoder;
use minenav_drivers::uwb::tag_line;
mod common;

fuzz_target!(|data: &[u8]| {
    if let Ok(b) = tag_line::decode(data) {
        // Whatever decodes must encode and decode back to itself.
        let mut s = String::new();
        tag_line::encode(&b, &mut s);
        let again = tag_line::decode(s.as_bytes()).expect("own encoding decodes");
        assert_eq!(again.id, b.id);
        assert!((again.latitude_deg - b.latitude_deg).abs() <= 5e-10);
    }
    if let Ok(mut d) = TagLineDecoder::new(ClockConfig::default()) {
        common::feed_chunked(&mut d, data);
    }
});
