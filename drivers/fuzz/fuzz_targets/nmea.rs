#![no_main]
use libfuzzer_sys::fuzz_target;
use minenav_drivers::gnss::{GnssConfig, NmeaDecoder, NmeaState};
mod common;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let mut s = NmeaState::new();
        for line in text.split('\n') {
            let _ = s.feed(line);
        }
        let _ = s.fix();
    }
    for epoch_end in [None, Some("GGA".to_string())] {
        if let Ok(mut d) = NmeaDecoder::new(GnssConfig {
            epoch_end,
            ..GnssConfig::default()
        }) {
            common::feed_chunked(&mut d, data);
        }
    }
});
