//! UDP datagrams out of a libpcap capture (the `pcap-file` crate reads the container; this file
//! peels link, IPv4 and UDP headers and reassembles IPv4 fragments, which a capture of a sensor
//! on a 1500-byte MTU link contains: a 24 832-byte Ouster packet is 17 fragments there).
//! Used by the Ouster and the Livox replay sources alike.
//!
//! Link types: Ethernet (with 802.1Q / 802.1ad tags), Linux cooked v1 and v2, raw IP, BSD
//! loopback. Non-IPv4 and non-UDP packets are skipped and counted, never an error.

use anyhow::{Context, Result};
use pcap_file::DataLink;
use pcap_file::pcap::PcapReader;
use std::collections::VecDeque;
use std::io::Read;
use std::net::{Ipv4Addr, SocketAddrV4};

/// Fragmented datagrams being reassembled at once; older ones are dropped past this.
const MAX_PENDING_REASSEMBLIES: usize = 64;
const MAX_DATAGRAM: usize = 65_535;

/// Where a datagram came from and went, and when it was captured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UdpMeta {
    /// Capture time, ns since the Unix epoch.
    pub ts_ns: i64,
    pub src: SocketAddrV4,
    pub dst: SocketAddrV4,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PcapStats {
    pub records: u64,
    pub datagrams: u64,
    pub reassembled: u64,
    pub skipped_not_udp_ipv4: u64,
    pub truncated: u64,
    pub malformed: u64,
    pub fragments_dropped: u64,
}

struct Reassembly {
    key: (Ipv4Addr, Ipv4Addr, u16),
    data: Vec<u8>,
    /// Byte ranges received (start, end), in arrival order.
    have: Vec<(usize, usize)>,
    total: Option<usize>,
    ts_ns: i64,
}

impl Reassembly {
    fn is_complete(&mut self) -> bool {
        let Some(total) = self.total else {
            return false;
        };
        self.have.sort_unstable();
        let mut reach = 0;
        for &(a, b) in &self.have {
            if a > reach {
                return false;
            }
            reach = reach.max(b);
        }
        reach >= total
    }
}

pub struct UdpPcapReader<R: Read> {
    reader: PcapReader<R>,
    link: DataLink,
    ip: IpLayer,
}

/// IPv4/UDP state, apart from the reader so a record borrowed from it can be processed.
struct IpLayer {
    pending: VecDeque<Reassembly>,
    stats: PcapStats,
}

impl<R: Read> UdpPcapReader<R> {
    pub fn new(reader: R) -> Result<Self> {
        let reader =
            PcapReader::new(reader).context("not a libpcap capture (pcapng is not read)")?;
        let link = reader.header().datalink;
        Ok(Self {
            reader,
            link,
            ip: IpLayer {
                pending: VecDeque::new(),
                stats: PcapStats::default(),
            },
        })
    }

    pub fn stats(&self) -> PcapStats {
        self.ip.stats
    }

    /// Next UDP datagram: its payload replaces `payload`'s contents. `Ok(None)` at the end.
    pub fn next_into(&mut self, payload: &mut Vec<u8>) -> Result<Option<UdpMeta>> {
        loop {
            let Some(record) = self.reader.next_packet() else {
                return Ok(None);
            };
            let record = record.with_context(|| {
                format!(
                    "reading pcap record {} (file damaged or cut short)",
                    self.ip.stats.records + 1
                )
            })?;
            self.ip.stats.records += 1;
            if (record.data.len() as u64) < record.orig_len as u64 {
                self.ip.stats.truncated += 1;
                continue;
            }
            let ts_ns = i64::try_from(record.timestamp.as_nanos()).unwrap_or(i64::MAX);
            let Some(ip) = ipv4_of(self.link, &record.data) else {
                self.ip.stats.skipped_not_udp_ipv4 += 1;
                continue;
            };
            if let Some(meta) = self.ip.on_ipv4(ip, ts_ns, payload) {
                self.ip.stats.datagrams += 1;
                return Ok(Some(meta));
            }
        }
    }
}

impl IpLayer {
    fn on_ipv4(&mut self, ip: &[u8], ts_ns: i64, payload: &mut Vec<u8>) -> Option<UdpMeta> {
        if ip.len() < 20 || ip[0] >> 4 != 4 {
            self.stats.skipped_not_udp_ipv4 += 1;
            return None;
        }
        let ihl = (ip[0] & 0x0f) as usize * 4;
        let total = u16::from_be_bytes([ip[2], ip[3]]) as usize;
        if ihl < 20 || total < ihl || total > ip.len() {
            self.stats.malformed += 1;
            return None;
        }
        if ip[9] != 17 {
            self.stats.skipped_not_udp_ipv4 += 1;
            return None;
        }
        let src = Ipv4Addr::new(ip[12], ip[13], ip[14], ip[15]);
        let dst = Ipv4Addr::new(ip[16], ip[17], ip[18], ip[19]);
        let flags_frag = u16::from_be_bytes([ip[6], ip[7]]);
        let more = flags_frag & 0x2000 != 0;
        let offset = (flags_frag & 0x1fff) as usize * 8;
        let body = &ip[ihl..total];
        if !more && offset == 0 {
            return self.udp(body, src, dst, ts_ns, payload);
        }
        let id = u16::from_be_bytes([ip[4], ip[5]]);
        let key = (src, dst, id);
        let end = offset + body.len();
        if end > MAX_DATAGRAM {
            self.stats.malformed += 1;
            return None;
        }
        let idx = match self.pending.iter().position(|r| r.key == key) {
            Some(i) => i,
            None => {
                if self.pending.len() >= MAX_PENDING_REASSEMBLIES {
                    self.pending.pop_front();
                    self.stats.fragments_dropped += 1;
                }
                self.pending.push_back(Reassembly {
                    key,
                    data: Vec::new(),
                    have: Vec::new(),
                    total: None,
                    ts_ns,
                });
                self.pending.len() - 1
            }
        };
        let r = &mut self.pending[idx];
        if r.data.len() < end {
            r.data.resize(end, 0);
        }
        r.data[offset..end].copy_from_slice(body);
        r.have.push((offset, end));
        if !more {
            r.total = Some(end);
        }
        // The datagram's time is that of its last fragment: when it could first be read.
        r.ts_ns = ts_ns;
        if !r.is_complete() {
            return None;
        }
        let mut r = self.pending.remove(idx)?;
        let total = r.total.unwrap_or(r.data.len());
        r.data.truncate(total);
        self.stats.reassembled += 1;
        self.udp(&r.data, src, dst, r.ts_ns, payload)
    }

    fn udp(
        &mut self,
        udp: &[u8],
        src: Ipv4Addr,
        dst: Ipv4Addr,
        ts_ns: i64,
        payload: &mut Vec<u8>,
    ) -> Option<UdpMeta> {
        if udp.len() < 8 {
            self.stats.malformed += 1;
            return None;
        }
        let sport = u16::from_be_bytes([udp[0], udp[1]]);
        let dport = u16::from_be_bytes([udp[2], udp[3]]);
        let len = u16::from_be_bytes([udp[4], udp[5]]) as usize;
        if len < 8 || len > udp.len() {
            self.stats.malformed += 1;
            return None;
        }
        payload.clear();
        payload.extend_from_slice(&udp[8..len]);
        Some(UdpMeta {
            ts_ns,
            src: SocketAddrV4::new(src, sport),
            dst: SocketAddrV4::new(dst, dport),
        })
    }
}

/// The IPv4 packet inside one link-layer record, or None if it carries something else.
fn ipv4_of(link: DataLink, data: &[u8]) -> Option<&[u8]> {
    match link {
        DataLink::ETHERNET => {
            let mut off = 12;
            loop {
                let et = u16::from_be_bytes([*data.get(off)?, *data.get(off + 1)?]);
                match et {
                    0x8100 | 0x88a8 => off += 4,
                    0x0800 => return data.get(off + 2..),
                    _ => return None,
                }
            }
        }
        DataLink::LINUX_SLL => {
            let proto = u16::from_be_bytes([*data.get(14)?, *data.get(15)?]);
            (proto == 0x0800).then(|| data.get(16..)).flatten()
        }
        DataLink::LINUX_SLL2 => {
            let proto = u16::from_be_bytes([*data.first()?, *data.get(1)?]);
            (proto == 0x0800).then(|| data.get(20..)).flatten()
        }
        DataLink::RAW | DataLink::IPV4 => Some(data),
        DataLink::NULL | DataLink::LOOP => {
            let fam = data.get(..4)?;
            let v4 = fam == [2, 0, 0, 0] || fam == [0, 0, 0, 2];
            v4.then(|| data.get(4..)).flatten()
        }
        _ => None,
    }
}
