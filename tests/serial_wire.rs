//! Property tests of the serial wire format (`facebridge::wire::serial`): the accumulator never
//! panics on any input, recovers every frame of a valid stream however the reads are split, and
//! recovers every frame untouched by injected garbage or dropped bytes.

use facebridge::wire::serial::{Accumulator, FeedResult, FrameRepr, MarkerRecord, MAX_WIRE_LEN};
use proptest::prelude::*;

fn marker() -> impl Strategy<Value = MarkerRecord> {
    (any::<u16>(), any::<bool>(), any::<u8>(), any::<[u32; 3]>()).prop_map(|(id, occ, c, p)| {
        MarkerRecord {
            id,
            occluded: occ,
            confidence: c,
            position: p.map(f32::from_bits),
        }
    })
}

/// Frames with distinct, increasing sequence numbers (so a recovered frame identifies itself).
fn frames() -> impl Strategy<Value = Vec<(u64, Vec<MarkerRecord>)>> {
    prop::collection::vec(
        (any::<u64>(), prop::collection::vec(marker(), 0..40)),
        1..16,
    )
}

/// Each frame's wire bytes and its unstuffed bytes.
fn encode(frames: &[(u64, Vec<MarkerRecord>)]) -> Vec<(Vec<u8>, Vec<u8>)> {
    frames
        .iter()
        .enumerate()
        .map(|(i, (ts, markers))| {
            let f = FrameRepr {
                sequence: u32::try_from(i).unwrap() + 100,
                timestamp_us: *ts,
                markers,
            };
            let mut wire = vec![0u8; MAX_WIRE_LEN];
            let n = f.emit(&mut wire).unwrap();
            wire.truncate(n);
            let mut raw = vec![0u8; f.frame_len()];
            f.emit_unstuffed(&mut raw).unwrap();
            (wire, raw)
        })
        .collect()
}

/// Feeds `chunks` one after another, looping on the unconsumed remainder as a reader does.
/// Returns the unstuffed bytes of every frame yielded and the number of errors.
fn run(acc: &mut Accumulator, chunks: &[&[u8]]) -> (Vec<Vec<u8>>, usize) {
    let mut out = Vec::new();
    let mut errors = 0;
    for chunk in chunks {
        let mut rest: &[u8] = chunk;
        // Every non-`Consumed` outcome consumes at least the delimiter, so this terminates.
        loop {
            let before = rest.len();
            match acc.feed(rest) {
                FeedResult::Consumed => break,
                FeedResult::Frame { packet, remaining } => {
                    out.push(packet.as_bytes().to_vec());
                    rest = remaining;
                }
                FeedResult::Error { remaining, .. } => {
                    errors += 1;
                    rest = remaining;
                }
            }
            assert!(rest.len() < before, "feed made no progress");
        }
    }
    (out, errors)
}

fn split_at_points<'a>(stream: &'a [u8], cuts: &[usize]) -> Vec<&'a [u8]> {
    let mut points: Vec<usize> = cuts.iter().map(|c| c % (stream.len() + 1)).collect();
    points.sort_unstable();
    let mut chunks = Vec::new();
    let mut at = 0;
    for p in points {
        chunks.push(&stream[at..p]);
        at = p;
    }
    chunks.push(&stream[at..]);
    chunks
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..6000),
                                cuts in prop::collection::vec(any::<usize>(), 0..8)) {
        let mut acc = Accumulator::new();
        let chunks = split_at_points(&bytes, &cuts);
        let (frames, errors) = run(&mut acc, &chunks);
        let c = acc.counters();
        prop_assert_eq!(c.bytes, bytes.len() as u64);
        prop_assert_eq!(c.frames as usize, frames.len());
        prop_assert_eq!(
            (c.crc_errors + c.cobs_errors + c.oversize + c.malformed) as usize,
            errors
        );
    }

    #[test]
    fn split_valid_streams_recover_every_frame(frames in frames(),
                                               cuts in prop::collection::vec(any::<usize>(), 0..32)) {
        let enc = encode(&frames);
        let stream: Vec<u8> = enc.iter().flat_map(|(w, _)| w.iter().copied()).collect();
        let mut acc = Accumulator::new();
        let (got, errors) = run(&mut acc, &split_at_points(&stream, &cuts));
        prop_assert_eq!(errors, 0);
        let want: Vec<Vec<u8>> = enc.into_iter().map(|(_, raw)| raw).collect();
        prop_assert_eq!(got, want);
        prop_assert_eq!(acc.counters().lost_frames, 0);
    }

    #[test]
    fn garbage_and_drops_lose_only_the_frames_they_touch(
        frames in frames(),
        // (position, drop?, garbage bytes) — positions taken modulo the stream length.
        faults in prop::collection::vec(
            (any::<usize>(), any::<bool>(), prop::collection::vec(any::<u8>(), 1..40)),
            0..12),
        cuts in prop::collection::vec(any::<usize>(), 0..16),
    ) {
        let enc = encode(&frames);
        let mut spans = Vec::new();
        let mut stream = Vec::new();
        for (w, _) in &enc {
            spans.push((stream.len(), stream.len() + w.len()));
            stream.extend_from_slice(w);
        }
        // Apply the faults to the original positions: drop the byte at `p`, or insert garbage
        // before `p`.
        let mut drops = vec![false; stream.len()];
        let mut inserts: Vec<Vec<u8>> = vec![Vec::new(); stream.len() + 1];
        for (p, drop, garbage) in &faults {
            let p = p % (stream.len() + 1);
            if *drop && p < stream.len() {
                drops[p] = true;
            } else {
                inserts[p].extend_from_slice(garbage);
            }
        }
        let mut damaged = Vec::new();
        for (i, &b) in stream.iter().enumerate() {
            damaged.extend_from_slice(&inserts[i]);
            if !drops[i] {
                damaged.push(b);
            }
        }
        damaged.extend_from_slice(&inserts[stream.len()]);
        // A frame is intact when none of its bytes (delimiters included) was dropped and no
        // garbage went between its leading and trailing delimiter.
        let intact: Vec<bool> = spans
            .iter()
            .map(|&(s, e)| !drops[s..e].iter().any(|&d| d) && inserts[s + 1..e].iter().all(Vec::is_empty))
            .collect();

        let mut acc = Accumulator::new();
        let (got, _) = run(&mut acc, &split_at_points(&damaged, &cuts));
        // Nothing is invented: every frame recovered is one that was sent, in order.
        let raws: Vec<&Vec<u8>> = enc.iter().map(|(_, raw)| raw).collect();
        let mut next = 0;
        for g in &got {
            let at = raws[next..].iter().position(|r| *r == g);
            prop_assert!(at.is_some(), "recovered a frame that was never sent (or out of order)");
            next += at.unwrap() + 1;
        }
        // Every intact frame is recovered.
        for (i, ok) in intact.iter().enumerate() {
            if *ok {
                prop_assert!(got.contains(raws[i]), "intact frame {} lost", i);
            }
        }
    }
}
