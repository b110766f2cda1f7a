//! The `WheelSource` check on a `candump -L` log (the same decoder path the live SocketCAN loop
//! uses), with wheel layouts from the config and from a DBC file.

use minenav_drivers::can::signal::{ByteOrder, Signal};
use minenav_drivers::can::wheels::{DbcSignalConfig, SignalConfig};
use minenav_drivers::can::{CandumpSource, WheelDecoder, WheelsConfig};
use minenav_drivers::clock::{ClockConfig, ClockMap};
use minenav_drivers::source::{Next, WheelSource};
use std::fmt::Write;
use std::path::PathBuf;

/// Left and right counters as two big-endian u16 in one 8-byte frame, id 0x123 (= the DBC).
fn layouts() -> WheelsConfig {
    let c = |byte_offset| SignalConfig {
        id: 0x123,
        extended: false,
        byte_offset,
        bit_offset: 0,
        bit_length: 16,
        byte_order: ByteOrder::Big,
        signed: false,
        scale: 1.0,
        counter_wrap: None,
    };
    WheelsConfig {
        left: Some(c(0)),
        right: Some(c(2)),
        ..WheelsConfig::default()
    }
}

fn from_dbc() -> WheelsConfig {
    let s = |name: &str| DbcSignalConfig {
        message: "WHEEL_COUNTS".into(),
        signal: name.into(),
        counter_wrap: None,
    };
    WheelsConfig {
        dbc: Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/can_wheels.dbc")),
        left_dbc: Some(s("LEFT_COUNT")),
        right_dbc: Some(s("RIGHT_COUNT")),
        ..WheelsConfig::default()
    }
}

/// True cumulative pulses at frame k: left forward 37/frame, right 41/frame then reversing.
fn truth(k: i64) -> (i64, i64) {
    let right = if k < 150 {
        41 * k
    } else {
        41 * 150 - 23 * (k - 150)
    };
    (37 * k, right)
}

/// A log of 300 wheel frames at 10 ms with other traffic, an error frame, a bus-off and
/// restart, and a garbled line.
fn log() -> String {
    let enc = layouts().counters().expect("valid");
    let mut out = String::new();
    let t0_us: i64 = 1_700_000_000_000_000;
    let start = (40_000i64, 65_000i64); // raw counters at the start: right wraps soon
    for k in 0..300i64 {
        let t = t0_us + k * 10_000;
        let (l, r) = truth(k);
        let mut data = [0u8; 8];
        enc[0]
            .signal
            .put_raw(&mut data, (start.0 + l).rem_euclid(65_536));
        enc[1]
            .signal
            .put_raw(&mut data, (start.1 + r).rem_euclid(65_536));
        let hex: String = data.iter().map(|b| format!("{b:02X}")).collect();
        let _ = writeln!(
            out,
            "({}.{:06}) can0 123#{hex}",
            t / 1_000_000,
            t % 1_000_000
        );
        let _ = writeln!(
            out,
            "({}.{:06}) can0 1F334455#0102",
            t / 1_000_000,
            t % 1_000_000 + 1
        );
        match k {
            50 => {
                // CAN_ERR_FLAG | CAN_ERR_PROT
                let _ = writeln!(
                    out,
                    "({}.{:06}) can0 20000008#0000000000000000",
                    t / 1_000_000,
                    t % 1_000_000 + 2
                );
            }
            100 => {
                // bus-off, then the controller's restart notice
                let _ = writeln!(
                    out,
                    "({}.{:06}) can0 20000040#0000000000000000",
                    t / 1_000_000,
                    t % 1_000_000 + 2
                );
                let _ = writeln!(
                    out,
                    "({}.{:06}) can0 20000100#0000000000000000",
                    t / 1_000_000,
                    t % 1_000_000 + 3
                );
            }
            200 => {
                let _ = writeln!(out, "(garbled) can0 12#ZZ");
            }
            _ => {}
        }
    }
    out
}

fn check_wheel_source(src: &mut dyn WheelSource) {
    let mut got = Vec::new();
    loop {
        match src.next().expect("replay I/O") {
            Next::Item(s) => got.push(s),
            Next::Idle => {}
            Next::End => break,
        }
    }
    assert_eq!(got.len(), 300);
    for (k, s) in got.iter().enumerate() {
        assert_eq!((s.value.left, s.value.right), truth(k as i64), "frame {k}");
    }
    assert_eq!(got[0].t_ns, 1_700_000_000_000_000_000);
    assert!(got.windows(2).all(|w| w[1].t_ns - w[0].t_ns == 10_000_000));
    let h = src.health().snapshot();
    assert_eq!(h.frames_good, 300);
    assert_eq!(h.device_errors, 3, "protocol error, bus-off, restart");
    assert_eq!(h.bad_frame, 1, "the garbled line");
}

#[test]
fn candump_replay_with_config_layouts() {
    let counters = layouts().counters().expect("valid");
    let clock = ClockMap::new(ClockConfig::default()).expect("valid");
    let text = log();
    let mut src = CandumpSource::from_reader(text.as_bytes(), WheelDecoder::new(counters), clock);
    check_wheel_source(&mut src);
    assert!(!src.bus_off(), "restarted after the bus-off");
}

#[test]
fn candump_replay_with_dbc_layouts() {
    let counters = from_dbc().counters().expect("DBC parses");
    // The DBC says the same as the config layout.
    let cfg = layouts().counters().expect("valid");
    assert_eq!(counters[0].signal, cfg[0].signal);
    assert_eq!(counters[1].signal, cfg[1].signal);
    let path = std::env::temp_dir().join(format!("can_candump_{}.log", std::process::id()));
    std::fs::write(&path, log()).expect("write log");
    let clock = ClockMap::new(ClockConfig::default()).expect("valid");
    let mut src = CandumpSource::open(&path, WheelDecoder::new(counters), clock).expect("open");
    check_wheel_source(&mut src);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn dbc_signed_extended_signal_decodes_with_scale() {
    let dbc = minenav_drivers::can::wheels::load_dbc(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/can_wheels.dbc"),
    )
    .expect("parses");
    let msg = dbc
        .messages
        .iter()
        .find(|m| m.name == "WHEEL_SPEED_EXT")
        .expect("message");
    let sig = Signal::from_dbc(msg, &msg.signals[0]).expect("valid");
    assert!(sig.extended);
    assert_eq!(sig.can_id, 0x211);
    // -1.50 m/s = raw -150 = 0xFF6A little-endian.
    let v = sig.physical(&[0x6A, 0xFF, 0, 0, 0, 0, 0, 0]).expect("fits");
    assert!((v + 1.5).abs() < 1e-12, "{v}");
    let missing = DbcSignalConfig {
        message: "WHEEL_COUNTS".into(),
        signal: "NOPE".into(),
        counter_wrap: None,
    };
    let wc = WheelsConfig {
        right_dbc: Some(missing),
        ..from_dbc()
    };
    let e = format!("{:#}", wc.counters().expect_err("no such signal"));
    assert!(e.contains("wheels.right_dbc") && e.contains("NOPE"), "{e}");
}
