//! Lock-free, allocation-free channels between the runtime's tasks.
//!
//! - [`latest_cell`]: a latest-value cell (triple buffer, from the `triple_buffer`
//!   crate): one writer publishes whole values, one reader always sees the newest
//!   complete value; neither side ever blocks or allocates after construction.
//! - [`Spsc`]: a re-export of `heapless::spsc::Queue`, the bounded single-producer
//!   single-consumer ring used for frames, telemetry and log events. A full queue
//!   refuses the item (the caller counts the drop) instead of blocking.
//!
//! Which task writes and reads each channel, and its capacity, is documented in
//! ARCHITECTURE.md ("Runtime tasks and channels").

use std::sync::atomic::{AtomicU64, Ordering};

/// Bounded SPSC ring (`heapless::spsc::Queue`); capacity is `N - 1` items.
pub type Spsc<T, const N: usize> = heapless::spsc::Queue<T, N>;

/// Writing half of a latest-value cell.
pub struct Publisher<T: Copy + Send> {
    input: triple_buffer::Input<T>,
    published: std::sync::Arc<AtomicU64>,
}

/// Reading half of a latest-value cell.
pub struct Subscriber<T: Copy + Send> {
    output: triple_buffer::Output<T>,
    published: std::sync::Arc<AtomicU64>,
    seen: u64,
}

/// Creates a latest-value cell holding `initial`. Allocates once, here.
pub fn latest_cell<T: Copy + Send>(initial: T) -> (Publisher<T>, Subscriber<T>) {
    let (input, output) = triple_buffer::TripleBuffer::new(&initial).split();
    let published = std::sync::Arc::new(AtomicU64::new(0));
    (
        Publisher {
            input,
            published: published.clone(),
        },
        Subscriber {
            output,
            published,
            seen: 0,
        },
    )
}

impl<T: Copy + Send> Publisher<T> {
    /// Publishes a new value; wait-free, no allocation.
    pub fn publish(&mut self, value: T) {
        self.input.write(value);
        self.published.fetch_add(1, Ordering::Release);
    }

    /// Number of values published so far.
    pub fn published(&self) -> u64 {
        self.published.load(Ordering::Acquire)
    }
}

impl<T: Copy + Send> Subscriber<T> {
    /// Returns the newest published value (or the initial one); wait-free.
    pub fn latest(&mut self) -> T {
        self.seen = self.published.load(Ordering::Acquire);
        *self.output.read()
    }

    /// True if a value was published since the last [`Subscriber::latest`].
    pub fn has_new(&self) -> bool {
        self.published.load(Ordering::Acquire) != self.seen
    }

    /// Number of values published so far.
    pub fn published(&self) -> u64 {
        self.published.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reader_sees_initial_then_latest() {
        let (mut p, mut s) = latest_cell([0u32; 4]);
        assert_eq!(s.latest(), [0; 4]);
        assert!(!s.has_new());
        p.publish([1; 4]);
        p.publish([2; 4]);
        assert!(s.has_new());
        assert_eq!(s.latest(), [2; 4]);
        assert!(!s.has_new());
        assert_eq!(s.published(), 2);
    }

    #[test]
    fn values_are_never_torn_across_threads() {
        let (mut p, mut s) = latest_cell([0u64; 8]);
        let writer = std::thread::spawn(move || {
            for i in 1..=20_000u64 {
                p.publish([i; 8]);
            }
        });
        let mut last = 0;
        while last < 20_000 {
            let v = s.latest();
            assert!(v.iter().all(|&x| x == v[0]), "torn value {v:?}");
            assert!(v[0] >= last, "went backwards");
            last = v[0];
            if writer.is_finished() {
                last = s.latest()[0];
                assert_eq!(last, 20_000);
            }
        }
        writer.join().unwrap();
    }

    #[test]
    fn spsc_full_queue_refuses() {
        let mut q: Spsc<u8, 4> = Spsc::new();
        let (mut tx, mut rx) = q.split();
        assert!(tx.enqueue(1).is_ok() && tx.enqueue(2).is_ok() && tx.enqueue(3).is_ok());
        assert_eq!(tx.enqueue(4), Err(4));
        assert_eq!(rx.dequeue(), Some(1));
    }
}
