#![no_main]
use libfuzzer_sys::fuzz_target;
use minenav_drivers::kvh::{KvhConfig, KvhDecoder, frame};
mod common;

fuzz_target!(|data: &[u8]| {
    let _ = frame::decode(data);
    for format in [frame::Format::A, frame::Format::B] {
        let cfg = KvhConfig {
            format,
            ..KvhConfig::default()
        };
        if let Ok(mut d) = KvhDecoder::new(cfg) {
            common::feed_chunked(&mut d, data);
        }
    }
});
