//! `decode_pcap` (what `minenav decode ouster` runs): one JSON line per frame with the SDK's
//! numbers, and PLY files whose vertex count is the frame's valid pixels.

use minenav_drivers::decode::DecodeOptions;
use minenav_drivers::ouster::decode_pcap;
use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ouster")
        .join(name)
}

#[test]
fn decodes_the_low_bandwidth_capture_to_json_and_ply() {
    let dir = std::env::temp_dir().join(format!("minenav-ouster-decode-{}", std::process::id()));
    let opts = DecodeOptions {
        metadata: Some(data("OS-1-128_v2.3.0_1024x10.json")),
        config: None,
        points_dir: Some(dir.clone()),
    };
    let mut out = Vec::new();
    let summary =
        decode_pcap(&data("OS-1-128_v2.3.0_1024x10_lb_n3.pcap"), &opts, &mut out).unwrap();
    assert_eq!(summary.measurements, 3);
    assert_eq!(summary.health.frames_good, 192);
    let lines: Vec<serde_json::Value> = String::from_utf8(out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let ids: Vec<u64> = lines
        .iter()
        .map(|l| l["frame_id"].as_u64().unwrap())
        .collect();
    let valid: Vec<u64> = lines.iter().map(|l| l["valid"].as_u64().unwrap()).collect();
    assert_eq!(ids, [1795, 1796, 1797]);
    assert_eq!(valid, [107_647, 107_357, 107_532]);
    assert!(
        lines
            .iter()
            .all(|l| l["partial"] == false && l["points"] == 131_072)
    );
    for (i, (id, n)) in ids.iter().zip(&valid).enumerate() {
        let ply = std::fs::read(dir.join(format!("ouster_{i:06}_frame{id}.ply"))).unwrap();
        let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let header = std::str::from_utf8(&ply[..end]).unwrap();
        assert!(
            header.contains(&format!("element vertex {n}\n")),
            "{header}"
        );
        assert_eq!(ply.len() - end, *n as usize * 20);
    }
    std::fs::remove_dir_all(&dir).ok();
    let no_meta = DecodeOptions::default();
    let e = decode_pcap(&data("crc_test.pcap"), &no_meta, &mut Vec::new()).unwrap_err();
    assert!(e.to_string().contains("--metadata"), "{e}");
}
