//! The DWM1001 `dwm_loc_get` decoder on a real 101-byte response (tag seeing 4 anchors; from the
//! MIT-licensed decawave-1001-rjg test suite, see ../shared/data/SOURCES.md), every field.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::serial::{ReplayBytes, StreamSource};
use minenav_drivers::source::{Next, Source};
use minenav_drivers::uwb::DwmDecoder;
use minenav_drivers::uwb::dwm1001::{self, AnchorRange, DwmError, DwmLocation, DwmPosition};
use std::path::PathBuf;

fn capture() -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/uwb/dwm1001_loc_get_tag_4anchors.bin");
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn expected() -> DwmLocation {
    let anchor_pos = DwmPosition {
        x_mm: 513,
        y_mm: 5,
        z_mm: 251,
        quality: 15,
    };
    DwmLocation {
        position: DwmPosition {
            x_mm: 513,
            y_mm: 5,
            z_mm: 251,
            quality: 15,
        },
        ranges: [0x0A01u64, 0x0B02, 0x0C03, 0x0D04]
            .iter()
            .map(|&address| AnchorRange {
                address,
                distance_mm: 5,
                quality: 100,
                anchor_position: Some(anchor_pos),
            })
            .collect(),
    }
}

#[test]
fn every_field_of_the_real_response() {
    let bytes = capture();
    assert_eq!(bytes.len(), 101);
    let (loc, used) = dwm1001::decode(&bytes).expect("valid response");
    assert_eq!(used, 101);
    assert_eq!(loc, expected());
    // And the encoder writes exactly the device's bytes back.
    let mut out = Vec::new();
    dwm1001::encode(&loc, &mut out);
    assert_eq!(out, bytes);
}

#[test]
fn truncations_and_errors_are_reported_not_panicked() {
    let bytes = capture();
    for n in 0..bytes.len() {
        assert!(
            matches!(dwm1001::decode(&bytes[..n]), Err(DwmError::Incomplete(_))),
            "{n} bytes"
        );
    }
    assert_eq!(
        dwm1001::decode(&[0x40, 0x01, 0x04]),
        Err(DwmError::Module(4))
    );
    let mut wrong_len = bytes.clone();
    wrong_len[19] = 0x50;
    assert_eq!(
        dwm1001::decode(&wrong_len),
        Err(DwmError::BadLength(0x49, 0x50, 81))
    );
}

#[test]
fn a_capture_of_polls_with_noise_between_replays() {
    let one = capture();
    let mut stream = vec![0xAA, 0x55];
    stream.extend_from_slice(&one);
    stream.extend_from_slice(&[0x40, 0x01, 0x02]); // the module said "internal error"
    stream.extend_from_slice(&one);
    stream.extend_from_slice(&one[..50]); // cut off
    let replay = ReplayBytes::new(&stream[..], 0, 115_200).expect("baud");
    let mut src = StreamSource::new(
        DwmDecoder::new(ClockConfig::default()).expect("valid"),
        replay,
    );
    let mut got = Vec::new();
    while let Next::Item(s) = src.next().expect("io") {
        got.push(s);
    }
    assert_eq!(got.len(), 2);
    assert!(got.iter().all(|s| s.value == expected()));
    assert!(got[1].t_ns > got[0].t_ns);
    let h = src.health().snapshot();
    assert_eq!((h.frames_good, h.device_errors, h.resyncs), (2, 1, 1));
    assert_eq!(h.bad_frame, 2, "leading noise + the truncated tail");
}
