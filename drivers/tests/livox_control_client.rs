//! The Livox HAP control client against a fake HAP on 127.0.0.1. The fake speaks the SDK2
//! command protocol with its own framing code (its CRCs straight from the `crc` catalogue, its
//! ACK checked against the hand-computed bytes of tests/livox_protocol.rs), reads the
//! key-value list of each request, and answers correctly, with garbage, late, or not at all.

use crc::{CRC_16_IBM_3740, CRC_32_ISO_HDLC, Crc};
use minenav_drivers::livox::control::{
    KEY_IMU_DATA_EN, KEY_IMU_HOST_IP, KEY_PCL_DATA_TYPE, KEY_POINT_HOST_IP, KEY_WORK_MODE,
};
use minenav_drivers::livox::{ControlConfig, ControlFailure, HapControl};
use std::collections::BTreeMap;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::mpsc;
use std::thread;
use std::time::Duration;

const CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);
const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// The fake HAP's ACK of a parameter configuration (cmd_type 1, sender_type 1).
fn hap_ack(seq: u32, cmd_id: u16, ret_code: u8, error_key: u16) -> Vec<u8> {
    let data = [vec![ret_code], error_key.to_le_bytes().to_vec()].concat();
    let mut b = vec![0xAA, 0x00];
    b.extend_from_slice(&((24 + data.len()) as u16).to_le_bytes());
    b.extend_from_slice(&seq.to_le_bytes());
    b.extend_from_slice(&cmd_id.to_le_bytes());
    b.extend_from_slice(&[1, 1, 0, 0, 0, 0, 0, 0]);
    let c16 = CRC16.checksum(&b);
    b.extend_from_slice(&c16.to_le_bytes());
    b.extend_from_slice(&CRC32.checksum(&data).to_le_bytes());
    b.extend_from_slice(&data);
    b
}

/// A request as the fake HAP reads it: (seq, cmd_id, key → value).
type Request = (u32, u16, BTreeMap<u16, Vec<u8>>);

/// Reads a request, CRCs checked.
fn read_request(b: &[u8]) -> Option<Request> {
    if b.len() < 28 || b[0] != 0xAA || u16::from_le_bytes([b[2], b[3]]) as usize != b.len() {
        return None;
    }
    if CRC16.checksum(&b[..18]) != u16::from_le_bytes([b[18], b[19]]) {
        return None;
    }
    let data = &b[24..];
    if CRC32.checksum(data) != u32::from_le_bytes([b[20], b[21], b[22], b[23]]) {
        return None;
    }
    let (seq, cmd) = (
        u32::from_le_bytes([b[4], b[5], b[6], b[7]]),
        u16::from_le_bytes([b[8], b[9]]),
    );
    let n = u16::from_le_bytes([data[0], data[1]]) as usize;
    let mut kv = BTreeMap::new();
    let mut o = 4;
    for _ in 0..n {
        let key = u16::from_le_bytes([data[o], data[o + 1]]);
        let len = u16::from_le_bytes([data[o + 2], data[o + 3]]) as usize;
        kv.insert(key, data[o + 4..o + 4 + len].to_vec());
        o += 4 + len;
    }
    Some((seq, cmd, kv))
}

#[derive(Clone, Copy)]
enum Behaviour {
    Answers,
    /// Ignores the first request, answers the retry.
    AnswersSecondAttempt,
    /// Answers with bytes that are not a valid frame (bad CRC, junk), then nothing.
    Garbage,
    /// Answers valid frames that are not the ACK: wrong sequence number, request type.
    WrongAck,
    Silent,
    Refuses,
}

/// Runs a fake HAP until `n` requests arrived; returns its address and the requests.
fn fake_hap(behaviour: Behaviour, n: usize) -> (SocketAddr, mpsc::Receiver<Request>) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let addr = sock.local_addr().unwrap();
    let (tx, rx) = mpsc::channel();
    thread::spawn(move || {
        let mut buf = [0u8; 1500];
        for i in 0..n {
            let Ok((len, from)) = sock.recv_from(&mut buf) else {
                return;
            };
            let Some((seq, cmd, kv)) = read_request(&buf[..len]) else {
                return;
            };
            tx.send((seq, cmd, kv)).unwrap();
            let reply = match behaviour {
                Behaviour::Answers => vec![hap_ack(seq, cmd, 0, 0)],
                Behaviour::AnswersSecondAttempt if i == 0 => vec![],
                Behaviour::AnswersSecondAttempt => vec![hap_ack(seq, cmd, 0, 0)],
                Behaviour::Garbage => {
                    let mut bad = hap_ack(seq, cmd, 0, 0);
                    bad[26] ^= 0xff; // data: CRC-32 fails
                    vec![bad, b"hello".to_vec(), vec![0xAA; 40]]
                }
                Behaviour::WrongAck => {
                    let mut request_echo = hap_ack(seq, cmd, 0, 0);
                    request_echo[10] = 0; // a request, not an ACK (header CRC redone)
                    let c = CRC16.checksum(&request_echo[..18]);
                    request_echo[18..20].copy_from_slice(&c.to_le_bytes());
                    vec![hap_ack(seq.wrapping_add(100), cmd, 0, 0), request_echo]
                }
                Behaviour::Silent => vec![],
                Behaviour::Refuses => vec![hap_ack(seq, cmd, 1, KEY_WORK_MODE)],
            };
            for r in reply {
                sock.send_to(&r, from).unwrap();
            }
        }
    });
    (addr, rx)
}

fn client(lidar: SocketAddr) -> HapControl {
    HapControl::open(&ControlConfig {
        lidar,
        bind: "127.0.0.1:0".parse().unwrap(),
        ack_timeout_ms: 150,
        attempts: 3,
    })
    .unwrap()
}

#[test]
fn the_fake_hap_acks_like_the_documented_bytes() {
    // tests/livox_protocol.rs ACK_FRAME: seq 1, cmd 0x0100, ret 0, hand-computed CRCs.
    let hand = "aa001b00010000000001010100000000000075e312d941ff000000";
    let ours: String = hap_ack(1, 0x0100, 0, 0)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    assert_eq!(ours, hand);
}

#[test]
fn configures_streaming_to_this_host_and_gets_the_ack() {
    let (hap, requests) = fake_hap(Behaviour::Answers, 2);
    let mut c = client(hap);
    let host = Ipv4Addr::new(192, 168, 1, 5);
    let ack = c
        .configure_streaming(host, 57001, Some(58001), true)
        .unwrap();
    assert_eq!((ack.ret_code, ack.error_key), (0, 0));
    let (seq, cmd, kv) = requests.recv().unwrap();
    assert_eq!(cmd, 0x0100);
    // Host IP, host port, LiDAR port (the SDK2 `HostIpInfo` value), little-endian ports.
    let mut point = vec![192, 168, 1, 5];
    point.extend_from_slice(&57001u16.to_le_bytes());
    point.extend_from_slice(&57000u16.to_le_bytes());
    assert_eq!(kv[&KEY_POINT_HOST_IP], point);
    assert_eq!(kv[&KEY_IMU_HOST_IP][4..6], 58001u16.to_le_bytes());
    assert_eq!(kv[&KEY_PCL_DATA_TYPE], [1]);
    assert_eq!(kv[&KEY_IMU_DATA_EN], [1]);
    assert_eq!(kv[&KEY_WORK_MODE], [1], "work mode normal: start sampling");
    // A second command: work mode alone, with the next sequence number.
    c.start_streaming().unwrap();
    let (seq2, _, kv2) = requests.recv().unwrap();
    assert_eq!(seq2, seq + 1);
    assert_eq!(kv2.keys().copied().collect::<Vec<_>>(), [KEY_WORK_MODE]);
    let s = c.stats();
    assert_eq!((s.requests, s.sends, s.acks, s.failures), (2, 2, 2, 0));
}

#[test]
fn without_an_imu_port_the_hap_is_told_to_send_no_imu_samples() {
    let (hap, requests) = fake_hap(Behaviour::Answers, 1);
    let mut c = client(hap);
    c.configure_streaming(Ipv4Addr::LOCALHOST, 57001, None, true)
        .unwrap();
    let (_, _, kv) = requests.recv().unwrap();
    assert!(!kv.contains_key(&KEY_IMU_HOST_IP), "{kv:?}");
    assert_eq!(kv[&KEY_IMU_DATA_EN], [0], "IMU off, said explicitly");
    assert_eq!(kv[&KEY_POINT_HOST_IP][..6], [127, 0, 0, 1, 0xa9, 0xde]);
    assert_eq!(kv[&KEY_WORK_MODE], [1]);
}

#[test]
fn retries_after_a_lost_ack() {
    let (hap, requests) = fake_hap(Behaviour::AnswersSecondAttempt, 2);
    let mut c = client(hap);
    c.start_streaming().unwrap();
    let (s1, _, _) = requests.recv().unwrap();
    let (s2, _, _) = requests.recv().unwrap();
    assert_eq!(s1, s2, "a retry repeats the sequence number");
    let s = c.stats();
    assert_eq!((s.sends, s.timeouts, s.acks, s.failures), (2, 1, 1, 0));
}

#[test]
fn garbage_and_wrong_acks_are_counted_and_the_command_fails() {
    for (behaviour, what) in [
        (Behaviour::Garbage, "garbage"),
        (Behaviour::WrongAck, "wrong"),
    ] {
        let (hap, _requests) = fake_hap(behaviour, 3);
        let mut c = client(hap);
        let e = c.start_streaming().unwrap_err();
        assert!(
            matches!(e, ControlFailure::NoAck { attempts: 3, .. }),
            "{e}"
        );
        let s = c.stats();
        assert_eq!((s.sends, s.timeouts, s.acks, s.failures), (3, 3, 0, 1));
        match what {
            "garbage" => assert_eq!(s.bad_frames, 9, "three bad datagrams per attempt"),
            _ => assert_eq!(s.stray, 6, "two valid non-ACKs per attempt"),
        }
    }
}

#[test]
fn silence_times_out_after_every_attempt() {
    let (hap, requests) = fake_hap(Behaviour::Silent, 3);
    let mut c = client(hap);
    let t = std::time::Instant::now();
    let e = c.start_streaming().unwrap_err();
    let waited = t.elapsed();
    assert!(e.to_string().contains("after 3 attempts of 150 ms"), "{e}");
    assert!(waited >= Duration::from_millis(450), "{waited:?}");
    assert_eq!(
        requests.iter().take(3).count(),
        3,
        "three sends reached the HAP"
    );
    assert_eq!(c.stats().failures, 1);
}

#[test]
fn a_refusal_names_the_key() {
    let (hap, _requests) = fake_hap(Behaviour::Refuses, 1);
    let mut c = client(hap);
    let e = c.start_streaming().unwrap_err();
    assert!(
        matches!(
            e,
            ControlFailure::Refused {
                ret_code: 1,
                error_key: KEY_WORK_MODE,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("key 0x001a"), "{e}");
    assert_eq!(c.stats().failures, 1);
}

#[test]
fn nobody_listening_is_a_timeout_not_an_error() {
    // A port with nobody on it: Linux reports ICMP port unreachable on the next receive.
    let dead = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let mut c = HapControl::open(&ControlConfig {
        lidar: dead,
        bind: "127.0.0.1:0".parse().unwrap(),
        ack_timeout_ms: 50,
        attempts: 2,
    })
    .unwrap();
    assert!(matches!(
        c.start_streaming(),
        Err(ControlFailure::NoAck { attempts: 2, .. })
    ));
    assert_eq!(c.stats().timeouts, 2);
}
