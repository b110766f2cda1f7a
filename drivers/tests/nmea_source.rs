//! The `GnssSource` check, run on a real receiver log (u-blox ZED-F9P, gpsd's regression suite)
//! sent through a real pseudo-terminal and replayed from the file.

use minenav_drivers::gnss::{GnssConfig, NmeaDecoder};
use minenav_drivers::serial::{LiveSerial, PtyPair, ReplayBytes, SerialConfig, StreamSource};
use minenav_drivers::source::{FixMode, GnssSource, Next};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn log_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/nmea/ublox-zed-f9p-nmea.log")
}

/// 29 epochs, each closed by its GBS sentence; every one a 3-D fix south of Dunedin, NZ.
fn check_gnss_source(src: &mut dyn GnssSource, deadline: Duration) {
    let start = Instant::now();
    let mut got = Vec::new();
    while got.len() < 29 && start.elapsed() < deadline {
        match src.next().expect("source I/O") {
            Next::Item(s) => got.push(s),
            Next::Idle => {}
            Next::End => break,
        }
    }
    assert_eq!(got.len(), 29);
    for f in &got {
        assert_eq!(f.value.mode, FixMode::Fix3d);
        let lat = f.value.latitude_deg.expect("lat");
        let lon = f.value.longitude_deg.expect("lon");
        assert!(
            (lat + 45.87756).abs() < 1e-4 && (lon - 170.50011).abs() < 1e-4,
            "{lat} {lon}"
        );
        assert!(f.value.sigma_lat_m.is_some(), "GST merged");
    }
    let utc: Vec<i64> = got.iter().map(|f| f.value.utc_ns.expect("dated")).collect();
    assert!(
        utc.windows(2).all(|w| w[1] - w[0] == 1_000_000_000),
        "1 Hz epochs"
    );
    // 2019-04-12T00:39:56Z
    assert_eq!(utc[0], 1_555_029_596_000_000_000);
    assert!(got.windows(2).all(|w| w[1].t_ns > w[0].t_ns));
    assert_eq!(src.health().snapshot().bad_crc, 0);
}

fn config() -> GnssConfig {
    GnssConfig {
        epoch_end: Some("GBS".into()),
        ..GnssConfig::default()
    }
}

#[test]
fn replay_source_passes_the_gnss_check() {
    let replay = ReplayBytes::open(&log_path(), 0, 38_400).expect("open log");
    let mut src = StreamSource::new(NmeaDecoder::new(config()).expect("valid"), replay);
    check_gnss_source(&mut src, Duration::from_secs(10));
}

#[test]
fn live_pty_source_passes_the_gnss_check() {
    let pty = PtyPair::open().expect("pty");
    let cfg = SerialConfig {
        path: pty.slave_path.to_string_lossy().into_owned(),
        baud: 38_400,
        read_timeout_ms: 50,
    };
    let live = LiveSerial::open(&cfg).expect("open pty slave");
    let bytes = std::fs::read(log_path()).expect("log");
    let mut master = pty.master;
    let writer = std::thread::spawn(move || {
        for chunk in bytes.chunks(512) {
            master.write_all(chunk).expect("write to pty master");
            std::thread::sleep(Duration::from_millis(3));
        }
        master
    });
    let mut src = StreamSource::new(NmeaDecoder::new(config()).expect("valid"), live);
    check_gnss_source(&mut src, Duration::from_secs(20));
    let _master = writer.join().expect("writer");
}
