//! Optional parallelism: the per-pair stages take the pipeline's worker pool (or none, for a
//! single thread) and run independent halves of their work, such as the left and the right
//! image, side by side. The results never depend on it.
//!
//! [`Workers`] is a small fork-join pool (one shared queue; the caller works too) whose idle
//! threads spin for a while before they park. A frame hands work over a few dozen times, and
//! on virtual machines waking a parked thread costs about 90 µs (measured here on rayon's
//! `join`, whose threads park after about 32 idle rounds: `examples/wake_latency.rs`), which
//! cost two threads 7-8 % of a frame. Spinning (with a yield between rounds, so that an
//! oversubscribed machine still gets on) makes a hand-over cost about a microsecond.

use std::cell::UnsafeCell;
use std::collections::VecDeque;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How long an idle helper keeps looking for work before it parks: longer than the gaps
/// inside a frame (tenths of a millisecond), short enough not to burn a core between frames
/// of a slow source.
const SPIN: Duration = Duration::from_millis(1);

/// Spin-loop hints between looks at the queue, and looks between yields.
const PAUSES: usize = 16;
const LOOKS_PER_YIELD: usize = 8;

/// A type-erased pointer to a [`StackJob`] waiting on its owner's stack.
struct JobRef {
    ptr: *const (),
    run: unsafe fn(*const ()),
}

// SAFETY: a `JobRef` is only created by `Workers::join` for a job whose closure and result
// are `Send`, and its owner waits until the job has run before the job goes out of scope.
unsafe impl Send for JobRef {}

/// The second half of a `join`, on its owner's stack until it has run.
struct StackJob<F, R> {
    f: UnsafeCell<Option<F>>,
    result: UnsafeCell<Option<std::thread::Result<R>>>,
    done: AtomicBool,
}

impl<F: FnOnce() -> R, R> StackJob<F, R> {
    fn new(f: F) -> Self {
        Self {
            f: UnsafeCell::new(Some(f)),
            result: UnsafeCell::new(None),
            done: AtomicBool::new(false),
        }
    }

    /// Runs the job (a panic is kept for the owner) and marks it done.
    ///
    /// # Safety
    /// `this` points to a live `StackJob<F, R>` that nobody else runs; it may be freed as soon
    /// as `done` is set, so nothing touches it after that.
    unsafe fn execute(this: *const ()) {
        // SAFETY: guaranteed by the caller.
        let job = unsafe { &*(this as *const Self) };
        // SAFETY: only the one thread that took the job off the queue gets here.
        let f = unsafe { (*job.f.get()).take() };
        if let Some(f) = f {
            let r = catch_unwind(AssertUnwindSafe(f));
            // SAFETY: as above; the owner reads the result only after `done`.
            unsafe { *job.result.get() = Some(r) };
        }
        job.done.store(true, Ordering::Release);
    }

    fn job_ref(&self) -> JobRef {
        JobRef {
            ptr: self as *const Self as *const (),
            run: Self::execute,
        }
    }
}

struct Shared {
    queue: Mutex<VecDeque<JobRef>>,
    /// Length of `queue`, read without the lock.
    queued: AtomicUsize,
    /// Helpers parked (or about to park) on `wake`.
    parked: AtomicUsize,
    sleep: Mutex<()>,
    wake: Condvar,
    /// Bumped by [`Workers::wake`]: parked helpers get up without a job.
    epoch: AtomicUsize,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, VecDeque<JobRef>> {
        // A job's panic is caught inside `StackJob::execute`, so the lock is never held by a
        // panicking thread; recover the guard anyway rather than panic.
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn push(&self, job: JobRef) {
        let mut q = self.lock();
        q.push_back(job);
        self.queued.store(q.len(), Ordering::SeqCst);
        drop(q);
        self.notify();
    }

    /// The oldest queued job (the largest piece of a split), if any.
    fn pop(&self) -> Option<JobRef> {
        if self.queued.load(Ordering::SeqCst) == 0 {
            return None;
        }
        let mut q = self.lock();
        let job = q.pop_front();
        self.queued.store(q.len(), Ordering::SeqCst);
        job
    }

    /// Takes the job at `ptr` back off the queue if no helper has started it.
    fn reclaim(&self, ptr: *const ()) -> bool {
        let mut q = self.lock();
        let found = q.iter().rposition(|j| std::ptr::eq(j.ptr, ptr));
        if let Some(i) = found {
            q.remove(i);
        }
        self.queued.store(q.len(), Ordering::SeqCst);
        found.is_some()
    }

    fn notify(&self) {
        // Pairs with the SeqCst increment of `parked` and re-check of `queued` in `park`: a
        // helper either sees the job or is woken here.
        if self.parked.load(Ordering::SeqCst) > 0 {
            let _g = self.sleep.lock().unwrap_or_else(|e| e.into_inner());
            self.wake.notify_all();
        }
    }

    fn park(&self) {
        let mut g = self.sleep.lock().unwrap_or_else(|e| e.into_inner());
        self.parked.fetch_add(1, Ordering::SeqCst);
        let epoch = self.epoch.load(Ordering::SeqCst);
        while self.queued.load(Ordering::SeqCst) == 0
            && !self.stop.load(Ordering::SeqCst)
            && self.epoch.load(Ordering::SeqCst) == epoch
        {
            g = self.wake.wait(g).unwrap_or_else(|e| e.into_inner());
        }
        self.parked.fetch_sub(1, Ordering::SeqCst);
    }

    fn helper(&self) {
        let mut idle_since = Instant::now();
        let mut looks = 0;
        while !self.stop.load(Ordering::SeqCst) {
            if let Some(job) = self.pop() {
                // SAFETY: queued by `Workers::join`, whose owner waits for it.
                unsafe { (job.run)(job.ptr) };
                idle_since = Instant::now();
                continue;
            }
            if idle_since.elapsed() >= SPIN {
                self.park();
                idle_since = Instant::now();
                continue;
            }
            pause(&mut looks);
        }
    }
}

/// A short busy wait, with a yield every few calls so that a thread that needs this core
/// gets it.
fn pause(looks: &mut usize) {
    for _ in 0..PAUSES {
        std::hint::spin_loop();
    }
    *looks += 1;
    if (*looks).is_multiple_of(LOOKS_PER_YIELD) {
        std::thread::yield_now();
    }
}

/// A fork-join pool of `threads` threads: the caller of [`Workers::join`] and `threads - 1`
/// helpers.
pub(crate) struct Workers {
    shared: Arc<Shared>,
    helpers: Vec<std::thread::JoinHandle<()>>,
}

impl std::fmt::Debug for Workers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workers")
            .field("threads", &self.threads())
            .finish()
    }
}

impl Workers {
    /// A pool of `threads` threads in all (0: one per available core).
    pub(crate) fn new(threads: usize) -> std::io::Result<Self> {
        let n = match threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let shared = Arc::new(Shared {
            queue: Mutex::new(VecDeque::new()),
            queued: AtomicUsize::new(0),
            parked: AtomicUsize::new(0),
            sleep: Mutex::new(()),
            wake: Condvar::new(),
            epoch: AtomicUsize::new(0),
            stop: AtomicBool::new(false),
        });
        let mut pool = Self {
            shared,
            helpers: Vec::new(),
        };
        for i in 1..n {
            let s = Arc::clone(&pool.shared);
            let h = std::thread::Builder::new()
                .name(format!("stereovo-{i}"))
                .spawn(move || s.helper())?;
            pool.helpers.push(h);
        }
        Ok(pool)
    }

    /// Threads working on a `join`, the caller included.
    pub(crate) fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Wakes parked helpers, so that they are spinning when the next work arrives (a frame
    /// calls this first, before its serial start).
    pub(crate) fn wake(&self) {
        // A wake-up racing a helper that is just parking can be missed: it only costs that
        // helper's latency, the next job wakes it.
        self.shared.epoch.fetch_add(1, Ordering::SeqCst);
        self.shared.notify();
    }

    /// Runs `a` here and `b` on whichever thread is free first (here too, after `a`, if none
    /// took it); returns when both are done. A panic in either is resumed here.
    pub(crate) fn join<A, B, RA, RB>(&self, a: A, b: B) -> (RA, RB)
    where
        A: FnOnce() -> RA + Send,
        B: FnOnce() -> RB + Send,
        RA: Send,
        RB: Send,
    {
        let job = StackJob::new(b);
        let jr = job.job_ref();
        let ptr = jr.ptr;
        self.shared.push(jr);
        let ra = catch_unwind(AssertUnwindSafe(a));
        if self.shared.reclaim(ptr) {
            // SAFETY: back off the queue, so nobody else can run it.
            unsafe { StackJob::<B, RB>::execute(ptr) };
        } else {
            // A helper runs it: help with other work meanwhile. `job` must outlive that run
            // (even if `a` panicked), so this loop comes before any unwinding.
            let mut looks = 0;
            while !job.done.load(Ordering::Acquire) {
                match self.shared.pop() {
                    // SAFETY: queued by a `join` whose owner waits for it.
                    Some(other) => unsafe { (other.run)(other.ptr) },
                    None => pause(&mut looks),
                }
            }
        }
        // SAFETY: `done` is set (Acquire above or our own run): the result is written and
        // nobody touches the job any more.
        let rb = unsafe { (*job.result.get()).take() };
        match (ra, rb) {
            (Err(p), _) | (Ok(_), Some(Err(p))) => resume_unwind(p),
            (Ok(ra), Some(Ok(rb))) => (ra, rb),
            // `execute` always stores a result when it finds the closure, and the closure is
            // taken only there.
            (Ok(_), None) => unreachable!("a joined job ran without leaving a result"),
        }
    }

    /// Calls `f` on every item, the items split in halves side by side.
    pub(crate) fn for_each_mut<T: Send>(&self, items: &mut [T], f: &(impl Fn(&mut T) + Sync)) {
        match items.len() {
            0 => {}
            1 => f(&mut items[0]),
            n => {
                let (l, r) = items.split_at_mut(n / 2);
                self.join(|| self.for_each_mut(l, f), || self.for_each_mut(r, f));
            }
        }
    }

    /// Piece length for splitting `n` items over the pool: about four pieces per thread (load
    /// balance), at least `min` items each (scheduling overhead).
    pub(crate) fn chunk_len(&self, n: usize, min: usize) -> usize {
        n.div_ceil(4 * self.threads()).max(min)
    }

    /// Calls `f` on each `chunk`-long piece of `items` (the last may be shorter), the pieces
    /// split in halves side by side.
    pub(crate) fn for_each_chunk_mut<T: Send>(
        &self,
        items: &mut [T],
        chunk: usize,
        f: &(impl Fn(&mut [T]) + Sync),
    ) {
        let chunk = chunk.max(1);
        if items.len() <= chunk {
            if !items.is_empty() {
                f(items);
            }
            return;
        }
        let (l, r) = items.split_at_mut(items.len().div_ceil(chunk) / 2 * chunk);
        self.join(
            || self.for_each_chunk_mut(l, chunk, f),
            || self.for_each_chunk_mut(r, chunk, f),
        );
    }

    /// `f(i, piece, state)` on each `block`-long piece of `items` (the last may be shorter),
    /// the threads taking the next piece from a counter as they come free: pieces whose cost
    /// varies are evened out to the last piece, which halves fixed in advance are not. Each
    /// thread works with its own element of `states` (grown to one per thread and kept); a
    /// thread's pieces come to it in increasing order of `i`, so `f` can record where each
    /// piece's results went and the caller can put them back in order.
    pub(crate) fn for_each_block<T: Sync, S: Send + Default>(
        &self,
        items: &[T],
        block: usize,
        states: &mut Vec<S>,
        f: impl Fn(usize, &[T], &mut S) + Sync,
    ) {
        let block = block.max(1);
        let pieces = items.len().div_ceil(block);
        let threads = self.threads().min(pieces.max(1));
        if states.len() < threads {
            states.resize_with(threads, S::default);
        }
        let next = AtomicUsize::new(0);
        // A thread still busy elsewhere when the others have taken every piece finds the
        // counter past the end and returns at once.
        self.for_each_mut(&mut states[..threads], &|s: &mut S| loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= pieces {
                break;
            }
            let lo = i * block;
            f(i, &items[lo..(lo + block).min(items.len())], s);
        });
    }

    /// `f(0), ..., f(n - 1)`, side by side, in order.
    pub(crate) fn map<R: Send>(&self, n: usize, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
        let mut slots: Vec<(usize, Option<R>)> = (0..n).map(|i| (i, None)).collect();
        self.for_each_mut(&mut slots, &|(i, r): &mut (usize, Option<R>)| {
            *r = Some(f(*i))
        });
        slots.into_iter().filter_map(|(_, r)| r).collect()
    }

    /// `f` on each `chunk`-long piece of `items` (the last may be shorter), side by side, in
    /// order, each piece with its own element of `scratch` (grown to the number of pieces and
    /// kept, so that the buffers are reused from call to call).
    pub(crate) fn map_chunks<T: Sync, S: Send + Default, R: Send>(
        &self,
        items: &[T],
        chunk: usize,
        scratch: &mut Vec<S>,
        f: impl Fn(&[T], &mut S) -> R + Sync,
    ) -> Vec<R> {
        let chunk = chunk.max(1);
        let n = items.len().div_ceil(chunk);
        if scratch.len() < n {
            scratch.resize_with(n, S::default);
        }
        let mut slots: Vec<(&[T], &mut S, Option<R>)> = items
            .chunks(chunk)
            .zip(scratch.iter_mut())
            .map(|(c, s)| (c, s, None))
            .collect();
        self.for_each_mut(&mut slots, &|(c, s, r): &mut (&[T], &mut S, Option<R>)| {
            *r = Some(f(c, s))
        });
        slots.into_iter().filter_map(|(_, _, r)| r).collect()
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        {
            let _g = self.shared.sleep.lock().unwrap_or_else(|e| e.into_inner());
            self.shared.wake.notify_all();
        }
        for h in self.helpers.drain(..) {
            let _ = h.join();
        }
    }
}

/// Runs `a` and `b`, side by side on `pool` when there is one, else one after the other.
pub(crate) fn join_in<A, B, RA, RB>(pool: Option<&Workers>, a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    match pool {
        Some(p) => p.join(a, b),
        None => (a(), b()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sum_tree(w: &Workers, xs: &[u64]) -> u64 {
        if xs.len() <= 4 {
            return xs.iter().sum();
        }
        let (l, r) = xs.split_at(xs.len() / 2);
        let (a, b) = w.join(|| sum_tree(w, l), || sum_tree(w, r));
        a + b
    }

    #[test]
    fn nested_joins_give_the_sequential_result_on_any_number_of_threads() {
        let xs: Vec<u64> = (0..10_000).map(|i| i * i % 977).collect();
        let want: u64 = xs.iter().sum();
        for n in [1, 2, 3, 8] {
            let w = Workers::new(n).unwrap();
            assert_eq!(w.threads(), n);
            for _ in 0..50 {
                assert_eq!(sum_tree(&w, &xs), want, "{n} threads");
            }
        }
    }

    #[test]
    fn map_and_map_chunks_keep_the_order() {
        let w = Workers::new(3).unwrap();
        assert_eq!(
            w.map(37, |i| i * 2),
            (0..37).map(|i| i * 2).collect::<Vec<_>>()
        );
        let xs: Vec<u32> = (0..101).collect();
        let mut scratch: Vec<u32> = Vec::new();
        let sums = w.map_chunks(&xs, 10, &mut scratch, |c, s| {
            *s += 1;
            c.iter().sum::<u32>()
        });
        // One scratch element per piece, each used once.
        assert_eq!(scratch, vec![1; 11]);
        let want: Vec<u32> = xs.chunks(10).map(|c| c.iter().sum()).collect();
        assert_eq!(sums, want);
        assert!(w.map(0, |i| i).is_empty());
        let mut v: Vec<u32> = (0..50).collect();
        w.for_each_mut(&mut v, &|x: &mut u32| *x *= 3);
        assert_eq!(v, (0..50).map(|i| i * 3).collect::<Vec<_>>());
        // Every piece exactly once, none longer than the chunk, none but the last shorter.
        for (n, chunk) in [(0, 4), (1, 4), (7, 7), (8, 7), (101, 10), (1000, 33)] {
            let mut v: Vec<(u32, usize)> = (0..n).map(|i| (i, 0)).collect();
            w.for_each_chunk_mut(&mut v, chunk, &|c: &mut [(u32, usize)]| {
                let len = c.len();
                c.iter_mut().for_each(|x| x.1 += len);
            });
            let want: Vec<(u32, usize)> = (0..n as usize)
                .map(|i| (i as u32, chunk.min(n as usize - i / chunk * chunk)))
                .collect();
            assert_eq!(v, want, "{n} items, chunks of {chunk}");
        }
    }

    #[test]
    fn for_each_block_runs_every_piece_once_each_thread_in_order() {
        for threads in [1, 2, 3] {
            let w = Workers::new(threads).unwrap();
            for (n, block) in [(0, 4), (1, 4), (7, 7), (100, 8), (1001, 16)] {
                let xs: Vec<usize> = (0..n).collect();
                // Each thread's state: the pieces it ran, (index, first item, length).
                let mut states: Vec<Vec<(usize, usize, usize)>> = Vec::new();
                w.for_each_block(&xs, block, &mut states, |i, piece, s| {
                    s.push((i, piece.first().copied().unwrap_or(0), piece.len()))
                });
                assert!(states.len() <= threads);
                for s in &states {
                    assert!(s.windows(2).all(|p| p[0].0 < p[1].0), "{s:?}");
                }
                let mut all: Vec<_> = states.concat();
                all.sort_unstable();
                let want: Vec<_> = xs
                    .chunks(block)
                    .enumerate()
                    .map(|(i, c)| (i, c[0], c.len()))
                    .collect();
                assert_eq!(all, want, "{threads} threads, {n} items, blocks of {block}");
            }
        }
    }

    #[test]
    fn a_panic_in_either_half_reaches_the_caller_and_the_pool_goes_on() {
        let w = Workers::new(2).unwrap();
        for first in [true, false] {
            let r = catch_unwind(AssertUnwindSafe(|| {
                w.join(
                    || {
                        if first {
                            panic!("a")
                        }
                    },
                    || {
                        if !first {
                            panic!("b")
                        }
                    },
                )
            }));
            assert!(r.is_err());
        }
        assert_eq!(w.join(|| 1, || 2), (1, 2));
    }

    #[test]
    fn a_parked_helper_wakes_for_a_job() {
        let w = Workers::new(2).unwrap();
        for _ in 0..3 {
            // Past the spin time the helper parks (polled: a loaded machine may be slow to
            // run it).
            let t = Instant::now();
            while w.shared.parked.load(Ordering::SeqCst) == 0
                && t.elapsed() < Duration::from_secs(5)
            {
                std::thread::sleep(SPIN);
            }
            assert_eq!(w.shared.parked.load(Ordering::SeqCst), 1);
            // `a` waits for `b` to start: only a woken helper can start it meanwhile.
            let started = AtomicBool::new(false);
            let (seen, ()) = w.join(
                || {
                    let t = Instant::now();
                    while !started.load(Ordering::SeqCst) && t.elapsed() < Duration::from_secs(5) {
                        std::hint::spin_loop();
                    }
                    started.load(Ordering::SeqCst)
                },
                || started.store(true, Ordering::SeqCst),
            );
            assert!(seen, "the parked helper did not take the job");
            w.wake();
        }
    }
}
