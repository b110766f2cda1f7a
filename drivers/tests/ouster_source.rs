//! One generic test of the `LidarSource` contract, run on the live UDP source (a real socket
//! pair on 127.0.0.1, the capture's payloads replayed into it) and on the pcap replay; both
//! must give the same frames. Also: a capture whose packets are IPv4 fragments (as on a
//! 1500-byte MTU link) gives the same datagrams as the unfragmented one.

use minenav_drivers::clock::ClockConfig;
use minenav_drivers::ouster::pcap::UdpPcapReader;
use minenav_drivers::ouster::{
    FrameAssembler, LidarFrame, LidarSource, PcapLidarSource, SensorInfo, UdpLidarSource,
};
use pcap_file::pcap::{PcapPacket, PcapWriter};
use std::net::UdpSocket;
use std::path::PathBuf;
use std::time::Duration;

const PCAP: &str = "OS-1-128_v2.3.0_1024x10_lb_n3.pcap";
const META: &str = "OS-1-128_v2.3.0_1024x10.json";
/// SDK facts for PCAP (tests/data/ouster_sdk_facts.json).
const FRAME_IDS: [u16; 3] = [1795, 1796, 1797];
const VALID_PIXELS: [usize; 3] = [107_647, 107_357, 107_532];

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ouster")
        .join(name)
}

fn info() -> SensorInfo {
    SensorInfo::from_file(&data(META)).unwrap()
}

fn datagrams(path: &std::path::Path) -> Vec<(u16, Vec<u8>)> {
    let mut r = UdpPcapReader::new(std::fs::File::open(path).unwrap()).unwrap();
    let mut buf = Vec::new();
    let mut out = Vec::new();
    while let Some(m) = r.next_into(&mut buf).unwrap() {
        out.push((m.dst.port(), buf.clone()));
    }
    out
}

/// The contract, for any source of this capture: three complete frames in order, with the
/// SDK's pixel counts, healthy counters, and then the end (or silence).
fn check_source<S: LidarSource<Frame = LidarFrame>>(src: &mut S) -> Vec<LidarFrame> {
    let mut frames = Vec::new();
    while let Some(f) = src.next_frame().unwrap() {
        frames.push(f);
        if frames.len() == 3 {
            break;
        }
    }
    assert_eq!(
        frames.iter().map(|f| f.frame_id).collect::<Vec<_>>(),
        FRAME_IDS
    );
    for (f, want) in frames.iter().zip(VALID_PIXELS) {
        assert!(
            f.is_complete(),
            "frame {}: {}/{} packets",
            f.frame_id,
            f.packets_received,
            f.packets_expected
        );
        assert_eq!(f.valid_pixel_count(), want);
        assert!(f.time_ns > 0, "stamped on the host clock");
    }
    assert!(
        src.next_frame().unwrap().is_none(),
        "nothing after the last frame"
    );
    let h = src.health();
    assert_eq!(h.frames_good, 192);
    assert_eq!(
        (h.bad_crc, h.bad_frame, h.gaps, h.late, h.resyncs),
        (0, 0, 0, 0, 0)
    );
    frames
}

/// Frames minus the fields that depend on when the bytes arrived.
fn content(mut frames: Vec<LidarFrame>) -> Vec<LidarFrame> {
    for f in &mut frames {
        f.host_time_ns = 0;
        f.time_ns = 0;
    }
    frames
}

#[test]
fn live_udp_and_pcap_replay_give_the_same_frames() {
    let info = info();
    let mut replay = PcapLidarSource::open(
        &data(PCAP),
        Some(7502),
        FrameAssembler::new(&info, true),
        ClockConfig::default(),
    )
    .unwrap();
    let from_file = content(check_source(&mut replay));

    // Live: bind to port 0 so parallel tests never collide; the sender plays the sensor.
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = rx.local_addr().unwrap();
    let mut live = UdpLidarSource::from_socket(
        rx,
        FrameAssembler::new(&info, true),
        ClockConfig::default(),
        Duration::from_millis(500),
    )
    .unwrap();
    let payloads: Vec<Vec<u8>> = datagrams(&data(PCAP))
        .into_iter()
        .filter(|(p, _)| *p == 7502)
        .map(|(_, b)| b)
        .collect();
    let sender = std::thread::spawn(move || {
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for p in &payloads {
            tx.send_to(p, addr).unwrap();
            // The sensor spaces its packets ~1.5 ms; a gentler pace than line rate keeps the
            // loopback from dropping under a loaded CI machine.
            std::thread::sleep(Duration::from_micros(300));
        }
    });
    let from_udp = content(check_source(&mut live));
    sender.join().unwrap();
    assert_eq!(from_udp, from_file);
}

#[test]
fn live_source_flushes_a_partial_frame_after_silence() {
    let info = info();
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = rx.local_addr().unwrap();
    let mut live = UdpLidarSource::from_socket(
        rx,
        FrameAssembler::new(&info, false),
        ClockConfig::default(),
        Duration::from_millis(200),
    )
    .unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let lidar: Vec<_> = datagrams(&data(PCAP))
        .into_iter()
        .filter(|(p, _)| *p == 7502)
        .collect();
    for (_, p) in lidar.iter().take(10) {
        tx.send_to(p, addr).unwrap();
    }
    let f = live
        .next_frame()
        .unwrap()
        .expect("the partial frame after the idle timeout");
    assert_eq!(
        (f.frame_id, f.packets_received, f.packets_expected),
        (1795, 10, 64)
    );
    assert!(!f.is_complete());
    assert_eq!(live.health().gaps, 54);
    assert!(
        live.next_frame().unwrap().is_none(),
        "silence, no frame in progress"
    );
}

/// Writes `datagrams` as Ethernet/IPv4/UDP with fragments of at most `mtu` bytes of IP, the
/// fragments of consecutive datagrams interleaved and the last fragment first (as switches and
/// kernels may reorder them), every other datagram behind an 802.1Q tag.
fn write_fragmented(path: &std::path::Path, datagrams: &[(u16, Vec<u8>)], mtu: usize) {
    let file = std::fs::File::create(path).unwrap();
    let mut w = PcapWriter::new(file).unwrap();
    let per_frag = (mtu - 20) / 8 * 8;
    let mut per_datagram: Vec<Vec<Vec<u8>>> = Vec::new();
    for (k, (port, payload)) in datagrams.iter().enumerate() {
        let mut udp = Vec::new();
        udp.extend_from_slice(&port.to_be_bytes());
        udp.extend_from_slice(&port.to_be_bytes());
        udp.extend_from_slice(&((payload.len() + 8) as u16).to_be_bytes());
        udp.extend_from_slice(&[0, 0]);
        udp.extend_from_slice(payload);
        let mut frags = Vec::new();
        for (i, chunk) in udp.chunks(per_frag).enumerate() {
            let more = (i + 1) * per_frag < udp.len();
            let mut eth = vec![0u8; 12];
            if k % 2 == 1 {
                eth.extend_from_slice(&[0x81, 0x00, 0x00, 0x07]);
            }
            eth.extend_from_slice(&[0x08, 0x00]);
            let total = (20 + chunk.len()) as u16;
            let flags_off = ((more as u16) << 13) | ((i * per_frag / 8) as u16);
            eth.extend_from_slice(&[0x45, 0]);
            eth.extend_from_slice(&total.to_be_bytes());
            eth.extend_from_slice(&(k as u16).to_be_bytes());
            eth.extend_from_slice(&flags_off.to_be_bytes());
            eth.extend_from_slice(&[64, 17, 0, 0, 10, 5, 5, 87, 10, 5, 5, 1]);
            eth.extend_from_slice(chunk);
            frags.push(eth);
        }
        frags.rotate_right(1);
        per_datagram.push(frags);
    }
    // Pairs of datagrams go out with their fragments alternating.
    let mut records: Vec<Vec<u8>> = Vec::new();
    for pair in per_datagram.chunks(2) {
        let n = pair.iter().map(Vec::len).max().unwrap_or(0);
        for i in 0..n {
            for frags in pair {
                if let Some(f) = frags.get(i) {
                    records.push(f.clone());
                }
            }
        }
    }
    for (i, r) in records.iter().enumerate() {
        let ts = Duration::from_micros(1_000_000 + i as u64 * 10);
        w.write_packet(&PcapPacket::new(ts, r.len() as u32, r))
            .unwrap();
    }
}

#[test]
fn fragmented_capture_reassembles_to_the_same_datagrams() {
    let original = datagrams(&data(PCAP));
    assert_eq!(original.len(), 222);
    let dir = std::env::temp_dir().join(format!("minenav-ouster-frag-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("fragmented.pcap");
    write_fragmented(&path, &original, 1500);
    let mut r = UdpPcapReader::new(std::fs::File::open(&path).unwrap()).unwrap();
    let mut buf = Vec::new();
    let mut got = Vec::new();
    while let Some(m) = r.next_into(&mut buf).unwrap() {
        got.push((m.dst.port(), buf.clone()));
    }
    let stats = r.stats();
    std::fs::remove_dir_all(&dir).ok();
    // Interleaving may change which of two datagrams completes first, nothing else.
    let (mut got, mut want) = (got, original);
    got.sort();
    want.sort();
    assert_eq!(got, want);
    // 8 456-byte lidar datagrams need 6 fragments; the 56-byte IMU ones none.
    assert_eq!(stats.reassembled, 192);
    assert_eq!(stats.records, 192 * 6 + 30);
}
