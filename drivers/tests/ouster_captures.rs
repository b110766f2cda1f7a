//! The Ouster decoder against real captures (ouster-sdk's test pcaps, BSD-3; see
//! ../shared/data/SOURCES.md): every number asserted here was computed by the vendor SDK, not
//! by this project.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::ouster::packet::{CrcStatus, LidarPacket, crc64};
use minenav_drivers::ouster::pcap::UdpPcapReader;
use minenav_drivers::ouster::{
    FrameAssembler, LidarFrame, LidarSource, PcapLidarSource, SensorInfo,
};
use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ouster")
        .join(name)
}

fn frames_of(
    pcap: &str,
    json: &str,
) -> (
    SensorInfo,
    Vec<LidarFrame>,
    minenav_drivers::health::HealthSnapshot,
) {
    let info = SensorInfo::from_file(&data(json)).unwrap();
    let asm = FrameAssembler::new(&info, true);
    let port = Some(info.udp_port_lidar.unwrap_or(7502));
    let mut src = PcapLidarSource::open(&data(pcap), port, asm, ClockConfig::default()).unwrap();
    let mut frames = Vec::new();
    while let Some(f) = src.next_frame().unwrap() {
        frames.push(f);
    }
    let h = src.health();
    (info, frames, h)
}

#[test]
fn os2_128_rng19_frame_matches_the_sdk() {
    let (_, frames, health) = frames_of(
        "OS-2-128-U1_v2.3.0_1024x10.pcap",
        "OS-2-128-U1_v2.3.0_1024x10.json",
    );
    assert_eq!(frames.len(), 1);
    let f = &frames[0];
    assert_eq!(f.frame_id, 1259);
    assert!(
        f.is_complete(),
        "{} of {} packets",
        f.packets_received,
        f.packets_expected
    );
    assert_eq!(f.valid_pixel_count(), 119_682);
    assert_eq!(f.range_sum_mm(), 2_210_930_148);
    let i = f.index(0, 0);
    assert_eq!(f.range_mm[i], 50_880);
    let [x, y, z] = f.xyz[i];
    let want = [-49.9531f32, 1.8050, 9.5748];
    for (got, want) in [x, y, z].iter().zip(want) {
        assert!(
            (got - want).abs() < 1e-3,
            "pixel (0,0) xyz {:?} vs SDK {:?}",
            [x, y, z],
            want
        );
    }
    assert_eq!(health.frames_good, 64);
    assert_eq!(
        (health.bad_crc, health.bad_frame, health.gaps, health.late),
        (0, 0, 0, 0)
    );
}

#[test]
fn os1_32_legacy_frame_matches_the_sdk() {
    let (_, frames, health) = frames_of(
        "OS-1-32-G_v2.1.1_1024x10.pcap",
        "OS-1-32-G_v2.1.1_1024x10.json",
    );
    assert_eq!(frames.len(), 1);
    let f = &frames[0];
    assert_eq!(f.frame_id, 638);
    assert!(f.is_complete());
    assert_eq!(f.valid_pixel_count(), 27_310);
    assert_eq!(f.range_sum_mm(), 484_039_339);
    assert_eq!(health.frames_good, 64);
}
