//! Telemetry and log files cut at 1000 random offsets keep every complete
//! record before the cut and report the cut; flipped bits are detected and
//! the damaged record skipped, never decoded into wrong values.

use neat_runtime::framing::{DamageKind, RunHeader};
use neat_runtime::rtlog::{self, Event};
use neat_runtime::telemetry::{self, TickRecord};
use neat_runtime::{Faults, State};

/// xorshift64*: deterministic offsets, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn header() -> RunHeader {
    RunHeader {
        format_version: neat_runtime::framing::FORMAT_VERSION,
        segment: 0,
        pid: 4242,
        run_started_realtime_ns: 1_800_000_000_000_000_000,
        anchor: neat_runtime::framing::ClockAnchor::now(),
    }
}

fn tick(i: u64) -> TickRecord {
    TickRecord {
        tick: i,
        deadline_ns: 1_000_000_000 + i * 50_000_000,
        woke_ns: 1_000_000_000 + i * 50_000_000 + 40_000 + i,
        tx_done_ns: 1_000_000_000 + i * 50_000_000 + 90_000,
        perception_seq: i / 3,
        speed_mps: i as f32 * 0.1,
        ctrl_steer: -0.01 * i as f32,
        brake: 0.5,
        faults: if i.is_multiple_of(7) {
            Faults::OVERRUN
        } else {
            Faults::NONE
        },
        state: State::Engaged as u8,
        red_light: i.is_multiple_of(2),
        ..Default::default()
    }
}

/// A telemetry file of `n` ticks and the byte offset where each record ends.
fn telemetry_file(n: u64) -> (Vec<u8>, Vec<usize>, Vec<TickRecord>) {
    let mut b = Vec::new();
    telemetry::file_preamble(&header(), &mut b);
    let (mut ends, mut recs) = (Vec::new(), Vec::new());
    for i in 0..n {
        let r = tick(i);
        telemetry::push_record(&mut b, &r);
        ends.push(b.len());
        recs.push(r);
    }
    (b, ends, recs)
}

fn event(i: u64) -> Event {
    let n = (i % 5) as u8;
    let mut args = [0u64; rtlog::MAX_ARGS];
    for (k, a) in args.iter_mut().enumerate().take(n as usize) {
        *a = i * 10 + k as u64;
    }
    Event {
        ts_ns: 2_000_000_000 + i * 1_000_000,
        callsite: (i % rtlog::CALLSITES.len() as u64) as u16,
        n,
        args,
    }
}

fn log_file(n: u64) -> (Vec<u8>, Vec<usize>, Vec<Event>) {
    let mut b = Vec::new();
    rtlog::file_preamble(&header(), &mut b);
    let (mut ends, mut evs) = (Vec::new(), Vec::new());
    for i in 0..n {
        let e = event(i);
        rtlog::push_event(&mut b, &e);
        ends.push(b.len());
        evs.push(e);
    }
    (b, ends, evs)
}

#[test]
fn telemetry_cut_at_1000_offsets_keeps_every_complete_record() {
    let (bytes, ends, recs) = telemetry_file(300);
    let mut pre = Vec::new();
    telemetry::file_preamble(&header(), &mut pre);
    let preamble = pre.len();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut cuts: Vec<usize> = (0..1000).map(|_| rng.below(bytes.len() + 1)).collect();
    cuts.extend([0, 1, 7, 8, 9, preamble, bytes.len()]);
    for cut in cuts {
        let f =
            telemetry::parse(&bytes[..cut], "cut").unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        assert_eq!(f.records.len(), complete, "cut at {cut}");
        assert_eq!(&f.records[..], &recs[..complete], "cut at {cut}");
        let on_boundary = [0, 8, preamble].contains(&cut) || ends.contains(&cut);
        if on_boundary {
            assert!(f.damage.is_empty(), "cut at {cut}: {:?}", f.damage);
        } else {
            assert_eq!(f.damage.len(), 1, "cut at {cut}: {:?}", f.damage);
            assert_eq!(f.damage[0].kind, DamageKind::Cut, "cut at {cut}");
            assert_eq!(f.damage[0].offset + f.damage[0].len, cut);
        }
        if cut >= preamble {
            assert!(f.header.is_some(), "cut at {cut}");
        }
    }
}

#[test]
fn log_cut_at_1000_offsets_keeps_every_complete_event() {
    let (bytes, ends, evs) = log_file(400);
    let mut pre = Vec::new();
    rtlog::file_preamble(&header(), &mut pre);
    let header_end = 8 + neat_runtime::framing::FRAME_HEADER_LEN + RunHeader::SIZE;
    let mut rng = Rng(0xD1B5_4A32_D192_ED03);
    for _ in 0..1000 {
        let cut = rng.below(bytes.len() + 1);
        let d = rtlog::decode(&bytes[..cut], "cut").unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        let got: Vec<Event> = d.events.iter().map(|e| e.event).collect();
        assert_eq!(got, evs[..complete], "cut at {cut}");
        let on_boundary = [0, 8, header_end, pre.len()].contains(&cut) || ends.contains(&cut);
        assert_eq!(
            d.damage.is_empty(),
            on_boundary,
            "cut at {cut}: {:?}",
            d.damage
        );
        if !on_boundary {
            assert_eq!(d.damage[0].kind, DamageKind::Cut, "cut at {cut}");
        }
    }
}

#[test]
fn flipped_bits_are_detected_and_never_decoded() {
    let (bytes, _, recs) = telemetry_file(200);
    let mut rng = Rng(0x1234_5678_9ABC_DEF1);
    for trial in 0..1000u32 {
        let mut b = bytes.clone();
        // One bit, or a burst of up to 8, anywhere after the magic.
        let flips = if trial.is_multiple_of(2) {
            1
        } else {
            1 + rng.below(8)
        };
        for _ in 0..flips {
            let at = 8 + rng.below(b.len() - 8);
            b[at] ^= 1 << rng.below(8);
        }
        let f = telemetry::parse(&b, "flip").unwrap();
        assert!(!f.damage.is_empty(), "trial {trial}: damage not reported");
        // Every record returned is one that was written, in order.
        let mut last = None;
        for r in &f.records {
            assert_eq!(
                *r, recs[r.tick as usize],
                "trial {trial}: a damaged record decoded"
            );
            assert!(last.is_none_or(|l| r.tick > l), "trial {trial}: order");
            last = Some(r.tick);
        }
        // Resynchronisation: each flip costs at most the record it hit.
        assert!(
            f.records.len() >= recs.len() - flips,
            "trial {trial}: {} of {} with {flips} flips",
            f.records.len(),
            recs.len()
        );
    }
    // The log likewise.
    let (bytes, _, evs) = log_file(200);
    for _ in 0..300 {
        let mut b = bytes.clone();
        let at = 8 + rng.below(b.len() - 8);
        b[at] ^= 1 << rng.below(8);
        let d = rtlog::decode(&b, "flip").unwrap();
        assert!(!d.damage.is_empty());
        for e in &d.events {
            assert!(
                evs.contains(&e.event),
                "a damaged event decoded: {:?}",
                e.event
            );
        }
        assert!(d.events.len() >= evs.len() - 1);
    }
}

#[test]
fn an_oversized_length_is_refused_before_reading_the_payload() {
    let (mut bytes, ends, _) = telemetry_file(3);
    // The second record's length field claims 60000 bytes.
    let second = ends[0];
    bytes[second + 4..second + 6].copy_from_slice(&60_000u16.to_le_bytes());
    let f = telemetry::parse(&bytes, "len").unwrap();
    assert_eq!(f.records.iter().map(|r| r.tick).collect::<Vec<_>>(), [0, 2]);
    assert_eq!(f.damage[0].kind, DamageKind::Corrupt);
}
