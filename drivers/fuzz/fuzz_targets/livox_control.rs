#![no_main]
//! Livox SDK2 control frames: decode, and a decoded frame survives encode → decode.
use libfuzzer_sys::fuzz_target;
use minenav_drivers::livox::control::{ControlFrame, parse_param_ack};

fuzz_target!(|data: &[u8]| {
    if let Ok(f) = ControlFrame::decode(data) {
        // Reserved bytes are not kept, so compare frames, not bytes.
        assert_eq!(ControlFrame::decode(&f.encode()).as_ref(), Ok(&f));
        let _ = parse_param_ack(&f);
    }
});
