//! The worker pool: a fixed number of OS threads that run the CPU work (decoding, detection,
//! planning) off the async runtime, fed by a bounded queue. A full queue refuses a job at once
//! (the caller answers RESOURCE_EXHAUSTED); a panic in a job is caught, reported to its caller,
//! and the worker goes on.

use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};

type Job = Box<dyn FnOnce() + Send + 'static>;

/// Counters shared with the workers.
#[derive(Default)]
pub struct PoolStats {
    pub busy: AtomicUsize,
    pub queued: AtomicUsize,
    pub completed: AtomicU64,
    pub panicked: AtomicU64,
}

/// A fixed pool with a bounded queue.
pub struct Pool {
    tx: Mutex<Option<SyncSender<Job>>>,
    pub workers: usize,
    pub capacity: usize,
    pub stats: Arc<PoolStats>,
    handles: Mutex<Vec<std::thread::JoinHandle<()>>>,
}

/// Why a job was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// Every worker is busy and the queue holds `capacity` jobs.
    Full { capacity: usize, workers: usize },
    /// The pool is shutting down.
    Closed,
}

impl Pool {
    /// Starts `workers` threads (at least one) and a queue of `capacity` waiting jobs.
    pub fn new(workers: usize, capacity: usize) -> Self {
        let workers = workers.max(1);
        let (tx, rx) = sync_channel::<Job>(capacity);
        let rx = Arc::new(Mutex::new(rx));
        let stats = Arc::new(PoolStats::default());
        let mut handles = Vec::new();
        for i in 0..workers {
            let rx: Arc<Mutex<Receiver<Job>>> = rx.clone();
            let stats = stats.clone();
            let h = std::thread::Builder::new()
                .name(format!("holeplan-worker-{i}"))
                .spawn(move || {
                    loop {
                        let job = {
                            let Ok(guard) = rx.lock() else { return };
                            match guard.recv() {
                                Ok(j) => j,
                                Err(_) => return, // the pool is gone
                            }
                        };
                        stats.queued.fetch_sub(1, Ordering::SeqCst);
                        stats.busy.fetch_add(1, Ordering::SeqCst);
                        // The job reports its own panics to its caller (see `submit`); this
                        // guard only keeps the worker alive whatever happens.
                        let _ = std::panic::catch_unwind(AssertUnwindSafe(job));
                        stats.busy.fetch_sub(1, Ordering::SeqCst);
                        stats.completed.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .expect("a worker thread starts");
            handles.push(h);
        }
        Pool {
            tx: Mutex::new(Some(tx)),
            workers,
            capacity,
            stats,
            handles: Mutex::new(handles),
        }
    }

    /// Queues `f`; the receiver gets its result, or `Err(message)` if it panicked.
    ///
    /// # Errors
    /// [`Refused`] when the queue is full or the pool is closed.
    pub fn submit<R, F>(
        &self,
        f: F,
    ) -> Result<tokio::sync::oneshot::Receiver<Result<R, String>>, Refused>
    where
        F: FnOnce() -> R + Send + 'static,
        R: Send + 'static,
    {
        let (otx, orx) = tokio::sync::oneshot::channel();
        let stats = self.stats.clone();
        let job: Job = Box::new(move || {
            let _ = otx.send(catch(&stats, f));
        });
        let guard = self.tx.lock().map_err(|_| Refused::Closed)?;
        let Some(tx) = guard.as_ref() else {
            return Err(Refused::Closed);
        };
        self.stats.queued.fetch_add(1, Ordering::SeqCst);
        match tx.try_send(job) {
            Ok(()) => Ok(orx),
            Err(e) => {
                self.stats.queued.fetch_sub(1, Ordering::SeqCst);
                Err(match e {
                    TrySendError::Full(_) => Refused::Full {
                        capacity: self.capacity,
                        workers: self.workers,
                    },
                    TrySendError::Disconnected(_) => Refused::Closed,
                })
            }
        }
    }

    /// Runs `f` here, its panic caught and counted: `Err(message)`.
    ///
    /// # Errors
    /// The panic's message.
    pub fn catch<R>(&self, f: impl FnOnce() -> R) -> Result<R, String> {
        catch(&self.stats, f)
    }

    /// Jobs running or waiting.
    pub fn in_flight(&self) -> usize {
        self.stats.busy.load(Ordering::SeqCst) + self.stats.queued.load(Ordering::SeqCst)
    }

    /// Stops taking jobs; the workers finish what they have and exit.
    pub fn close(&self) {
        if let Ok(mut g) = self.tx.lock() {
            g.take();
        }
    }

    /// Waits for the workers to exit (after [`Pool::close`]).
    pub fn join(&self) {
        let hs: Vec<_> = self
            .handles
            .lock()
            .map(|mut h| h.drain(..).collect())
            .unwrap_or_default();
        for h in hs {
            let _ = h.join();
        }
    }
}

/// Runs `f`, its panic caught and counted in `stats`.
fn catch<R>(stats: &PoolStats, f: impl FnOnce() -> R) -> Result<R, String> {
    std::panic::catch_unwind(AssertUnwindSafe(f)).map_err(|p| {
        stats.panicked.fetch_add(1, Ordering::Relaxed);
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a worker panicked".to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_queue_refuses_and_a_panic_keeps_the_pool() {
        let pool = Pool::new(1, 1);
        let (gate_tx, gate_rx) = std::sync::mpsc::channel::<()>();
        let gate_rx = Arc::new(Mutex::new(gate_rx));
        let g = gate_rx.clone();
        // One job holds the worker, one waits in the queue, the third is refused.
        let first = pool
            .submit(move || {
                let _ = g.lock().unwrap().recv();
                1
            })
            .unwrap();
        while pool.stats.busy.load(Ordering::SeqCst) == 0 {
            std::thread::yield_now();
        }
        let second = pool.submit(|| 2).unwrap();
        assert_eq!(
            pool.submit(|| 3).unwrap_err(),
            Refused::Full {
                capacity: 1,
                workers: 1
            }
        );
        gate_tx.send(()).unwrap();
        assert_eq!(first.blocking_recv().unwrap(), Ok(1));
        assert_eq!(second.blocking_recv().unwrap(), Ok(2));
        // A panic is answered, and the single worker still serves.
        let p = pool.submit(|| -> i32 { panic!("injected") }).unwrap();
        assert_eq!(p.blocking_recv().unwrap(), Err("injected".to_string()));
        assert_eq!(pool.submit(|| 4).unwrap().blocking_recv().unwrap(), Ok(4));
        assert_eq!(pool.stats.panicked.load(Ordering::Relaxed), 1);
        pool.close();
        assert_eq!(pool.submit(|| 5).unwrap_err(), Refused::Closed);
        pool.join();
    }
}
