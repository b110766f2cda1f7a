//! Every frame of every Ouster capture in ../shared/data/ouster against what the vendor SDK
//! (ouster-sdk 1.0.1) says about it: frame id, completeness, valid pixels, range sum, first
//! column time, and range + XYZ of 66 pixels per frame. The expected values were written by
//! `drivers/benches/ouster_sdk_xyz.py facts` into `tests/data/ouster_sdk_facts.json`.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::ouster::{
    FrameAssembler, LidarFrame, LidarSource, PcapLidarSource, SensorInfo,
};
use serde_json::Value;
use std::collections::HashMap;
use std::path::PathBuf;

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn decode(pcap: &str, meta: &str) -> Vec<LidarFrame> {
    let dir = manifest().join("../../shared/data/ouster");
    let info = SensorInfo::from_file(&dir.join(meta)).unwrap();
    let port = Some(info.udp_port_lidar.unwrap_or(7502));
    let asm = FrameAssembler::new(&info, true);
    let mut src =
        PcapLidarSource::open(&dir.join(pcap), port, asm, ClockConfig::default()).unwrap();
    let mut out = Vec::new();
    while let Some(f) = src.next_frame().unwrap() {
        out.push(f);
    }
    out
}

#[test]
fn all_frames_agree_with_the_vendor_sdk() {
    let text =
        std::fs::read_to_string(manifest().join("tests/data/ouster_sdk_facts.json")).unwrap();
    let facts: Value = serde_json::from_str(&text).unwrap();
    let mut decoded: HashMap<String, Vec<LidarFrame>> = HashMap::new();
    let mut n_frames = 0;
    let mut n_pixels = 0;
    let mut worst_m = 0.0f64;
    for fact in facts["frames"].as_array().unwrap() {
        let pcap = fact["pcap"].as_str().unwrap();
        let meta = fact["metadata"].as_str().unwrap();
        let frames = decoded
            .entry(pcap.to_owned())
            .or_insert_with(|| decode(pcap, meta));
        let id = fact["frame_id"].as_u64().unwrap() as u16;
        let f = frames
            .iter()
            .find(|f| f.frame_id == id)
            .unwrap_or_else(|| panic!("{pcap}: frame {id} not decoded"));
        assert_eq!(
            f.is_complete(),
            fact["complete"].as_bool().unwrap(),
            "{pcap} {id}"
        );
        assert_eq!(
            f.valid_pixel_count() as u64,
            fact["valid_pixels"].as_u64().unwrap(),
            "{pcap} {id}"
        );
        assert_eq!(
            f.range_sum_mm(),
            fact["range_sum_mm"].as_u64().unwrap(),
            "{pcap} {id}"
        );
        assert_eq!(
            f.start_time_ns(),
            fact["first_column_timestamp_ns"].as_u64(),
            "{pcap} {id}"
        );
        for px in fact["pixels"].as_array().unwrap() {
            let px: Vec<f64> = px
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let (row, col) = (px[0] as usize, px[1] as usize);
            let i = f.index(row, col);
            assert_eq!(
                f.range_mm[i] as f64, px[2],
                "{pcap} {id} range at ({row}, {col})"
            );
            for k in 0..3 {
                let err = (f.xyz[i][k] as f64 - px[3 + k]).abs();
                worst_m = worst_m.max(err);
                assert!(
                    err < 1e-4,
                    "{pcap} {id} ({row}, {col}) axis {k}: {} vs SDK {}",
                    f.xyz[i][k],
                    px[3 + k]
                );
            }
            n_pixels += 1;
        }
        n_frames += 1;
    }
    assert_eq!(n_frames, 7, "the facts file covers 7 frames in 4 captures");
    println!(
        "{n_frames} frames, {n_pixels} pixels, worst XYZ difference {:.1} µm",
        worst_m * 1e6
    );
    // No frame we decode that the SDK did not see.
    let total: usize = decoded.values().map(Vec::len).sum();
    assert_eq!(total, n_frames);
}
