//! The `BeaconSource` check, run on tag lines read live from a real pseudo-terminal and on the
//! same bytes replayed from a file.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::serial::{LiveSerial, PtyPair, ReplayBytes, SerialConfig, StreamSource};
use minenav_drivers::source::{BeaconSource, Next, TargetBeacon};
use minenav_drivers::uwb::TagLineDecoder;
use minenav_drivers::uwb::tag_line;
use std::io::Write;
use std::time::{Duration, Instant};

fn beacon(k: u32) -> TargetBeacon {
    TargetBeacon {
        id: 100 + k,
        latitude_deg: 39.123456789 + f64::from(k) * 1e-6,
        longitude_deg: -112.987654321,
        height_m: 1234.5 - f64::from(k),
        rssi_dbm: -80.0 - k as f32 * 0.5,
    }
}

/// 50 beacons, with line noise, one line with a broken checksum (#20) and one cut short (#30).
fn bytes() -> (Vec<u8>, Vec<u32>) {
    let mut out = b"\x00\xffboot\r\n".to_vec();
    let mut line = String::new();
    let mut kept = Vec::new();
    for k in 0..50 {
        tag_line::encode(&beacon(k), &mut line);
        let mut l = line.clone().into_bytes();
        match k {
            20 => l[10] = b'9',
            30 => l.truncate(20),
            _ => kept.push(k),
        }
        out.extend_from_slice(&l);
    }
    (out, kept)
}

fn check_beacon_source(src: &mut dyn BeaconSource, kept: &[u32], deadline: Duration) {
    let start = Instant::now();
    let mut got = Vec::new();
    while got.len() < kept.len() && start.elapsed() < deadline {
        match src.next().expect("source I/O") {
            Next::Item(s) => got.push(s),
            Next::Idle => {}
            Next::End => break,
        }
    }
    let ids: Vec<u32> = got.iter().map(|s| s.value.id).collect();
    assert_eq!(ids, kept.iter().map(|k| 100 + k).collect::<Vec<_>>());
    for (s, &k) in got.iter().zip(kept) {
        let want = beacon(k);
        assert!((s.value.latitude_deg - want.latitude_deg).abs() < 5e-10);
        assert!((s.value.longitude_deg - want.longitude_deg).abs() < 5e-10);
        assert!((s.value.height_m - want.height_m).abs() < 5e-4);
        assert!((s.value.rssi_dbm - want.rssi_dbm).abs() < 0.05);
    }
    assert!(got.windows(2).all(|w| w[1].t_ns >= w[0].t_ns));
    let h = src.health().snapshot();
    assert_eq!(h.frames_good, kept.len() as u64);
    assert_eq!(h.bad_crc, 1);
    assert_eq!(h.bad_frame, 1, "the line cut short by the next '$'");
}

#[test]
fn replay_source_passes_the_beacon_check() {
    let (bytes, kept) = bytes();
    let path = std::env::temp_dir().join(format!("uwb_replay_{}.txt", std::process::id()));
    std::fs::write(&path, &bytes).expect("write temp file");
    let replay = ReplayBytes::open(&path, 0, 115_200).expect("open");
    let mut src = StreamSource::new(
        TagLineDecoder::new(ClockConfig::default()).expect("ok"),
        replay,
    );
    check_beacon_source(&mut src, &kept, Duration::from_secs(10));
    let _ = std::fs::remove_file(&path);
}

#[test]
fn live_pty_source_passes_the_beacon_check() {
    let pty = PtyPair::open().expect("pty");
    let cfg = SerialConfig {
        path: pty.slave_path.to_string_lossy().into_owned(),
        baud: 115_200,
        read_timeout_ms: 50,
    };
    let live = LiveSerial::open(&cfg).expect("open pty slave");
    let (bytes, kept) = bytes();
    let mut master = pty.master;
    let writer = std::thread::spawn(move || {
        for chunk in bytes.chunks(97) {
            master.write_all(chunk).expect("write to pty master");
            std::thread::sleep(Duration::from_millis(2));
        }
        master
    });
    let mut src = StreamSource::new(
        TagLineDecoder::new(ClockConfig::default()).expect("ok"),
        live,
    );
    check_beacon_source(&mut src, &kept, Duration::from_secs(20));
    let _master = writer.join().expect("writer");
}
