//! `minenav decode` on real captures from ../shared/data (what a field engineer runs).

use std::process::Command;

fn data(rel: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel)
}

fn decode(args: &[&str]) -> (String, String, bool) {
    let out = Command::new(env!("CARGO_BIN_EXE_minenav"))
        .arg("decode")
        .args(args)
        .output()
        .unwrap();
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        out.status.success(),
    )
}

#[test]
fn nmea_log_decodes_to_json_lines() {
    let file = data("nmea/ublox-zed-f9p-nmea.log");
    let (stdout, stderr, ok) = decode(&["nmea", file.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(lines.len() > 5, "{} fixes", lines.len());
}

#[test]
fn ouster_capture_decodes_one_frame_with_the_sdk_valid_count() {
    let pcap = data("ouster/OS-2-128-U1_v2.3.0_1024x10.pcap");
    let meta = data("ouster/OS-2-128-U1_v2.3.0_1024x10.json");
    let (stdout, stderr, ok) = decode(&[
        "ouster",
        pcap.to_str().unwrap(),
        "--metadata",
        meta.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("1259"), "frame id 1259 expected: {stdout}");
    assert!(
        stdout.contains("119682"),
        "119,682 valid pixels expected: {stdout}"
    );
}

#[test]
fn unknown_kind_is_a_clear_error() {
    let (_, stderr, ok) = decode(&["velodyne", "/dev/null"]);
    assert!(!ok);
    assert!(stderr.contains("velodyne"), "{stderr}");
}
