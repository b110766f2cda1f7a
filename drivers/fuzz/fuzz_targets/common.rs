// Shared by the targets: feed bytes to a stream decoder in chunks whose sizes come from the
// input itself, so framing across read boundaries is fuzzed too.
use minenav_drivers::serial::{Chunk, StreamDecoder};
use std::collections::VecDeque;

pub fn feed_chunked<D: StreamDecoder>(d: &mut D, data: &[u8]) -> usize {
    let (sizes, bytes) = data.split_at(data.len().min(4));
    let mut out = VecDeque::new();
    let mut at = 0;
    let mut i = 0usize;
    while at < bytes.len() {
        let n = usize::from(sizes.get(i % sizes.len().max(1)).copied().unwrap_or(64)).max(1);
        let end = (at + n).min(bytes.len());
        let rx = Chunk {
            len: end - at,
            host_rx_ns: i as i64 * 997_000,
            live: i % 3 != 0,
        };
        d.push(&bytes[at..end], rx, &mut out);
        at = end;
        i += 1;
    }
    d.finish(&mut out);
    out.len()
}
