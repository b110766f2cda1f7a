#![no_main]
//! The pcap → UDP reader (link layers, IPv4 fragments) on arbitrary files.
use libfuzzer_sys::fuzz_target;
use minenav_drivers::ouster::pcap::UdpPcapReader;

fuzz_target!(|data: &[u8]| {
    if let Ok(mut r) = UdpPcapReader::new(data) {
        let mut buf = Vec::new();
        while let Ok(Some(_)) = r.next_into(&mut buf) {}
    }
});
