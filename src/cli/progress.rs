//! A progress line for long command-line work (`eval`, `synth`, bags): drawn on stderr, and
//! only when stderr is a terminal, so piped or captured output stays clean. At most ten
//! redraws a second.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

pub(crate) struct Progress {
    what: &'static str,
    total: Option<usize>,
    done: usize,
    started: Instant,
    drawn: Option<Instant>,
    on: bool,
}

impl Progress {
    /// A line counting `what`, out of `total` where it is known.
    pub(crate) fn new(what: &'static str, total: Option<usize>) -> Self {
        Progress {
            what,
            total,
            done: 0,
            started: Instant::now(),
            drawn: None,
            on: std::io::stderr().is_terminal(),
        }
    }

    /// Whether the line is drawn (stderr is a terminal).
    pub(crate) fn is_on(&self) -> bool {
        self.on
    }

    /// One more done.
    pub(crate) fn step(&mut self) {
        self.done += 1;
        if !self.on {
            return;
        }
        let now = Instant::now();
        if self
            .drawn
            .is_some_and(|t| now - t < Duration::from_millis(100))
        {
            return;
        }
        self.drawn = Some(now);
        self.draw();
    }

    fn draw(&self) {
        let secs = self.started.elapsed().as_secs_f64();
        let rate = self.done as f64 / secs.max(1e-9);
        let line = match self.total {
            Some(t) if t > 0 => {
                const WIDTH: usize = 30;
                let filled = (self.done.min(t) * WIDTH) / t;
                let eta = (t.saturating_sub(self.done)) as f64 / rate.max(1e-9);
                format!(
                    "[{}{}] {}/{} {} ({rate:.1}/s, {eta:.0} s left)",
                    "#".repeat(filled),
                    "-".repeat(WIDTH - filled),
                    self.done,
                    t,
                    self.what
                )
            }
            _ => format!("{} {} ({rate:.1}/s)", self.done, self.what),
        };
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r{line}\x1b[K");
        let _ = err.flush();
    }

    /// Draws the final count and ends the line.
    pub(crate) fn finish(&mut self) {
        if self.on && self.done > 0 {
            self.draw();
            let _ = writeln!(std::io::stderr());
        }
        self.on = false;
    }
}

/// A progress line that follows a counter others count up (the evaluation's scenes), drawn
/// from its own thread until dropped.
pub(crate) struct Watch {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

impl Watch {
    pub(crate) fn counter(
        what: &'static str,
        total: usize,
        counter: &'static std::sync::atomic::AtomicUsize,
    ) -> Self {
        use std::sync::atomic::Ordering;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let start = counter.load(Ordering::Relaxed);
        let flag = stop.clone();
        let handle = std::io::stderr().is_terminal().then(|| {
            std::thread::spawn(move || {
                let mut p = Progress::new(what, Some(total));
                while !flag.load(Ordering::Relaxed) {
                    let now = counter.load(Ordering::Relaxed) - start;
                    while p.done < now {
                        p.step();
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
                p.finish();
            })
        });
        Watch { stop, handle }
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}
