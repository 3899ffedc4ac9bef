//! Where the time goes: wall-clock time per named stage of a pipeline (`lernr build --profile`,
//! `lernr go --profile`, the per-stage tables of `docs/performance.md`).
//!
//! Stages are timed only while a [`record`] call is running; otherwise [`stage`] costs one relaxed atomic load.
//! A stage timed on several threads at once (the frames of a batch in parallel) adds up their times, so its
//! total is thread time, not wall time; [`Profile`] says which stages ran on several threads.
//!
//! ```
//! use lernr::core::profile::{record, stage};
//! let (sum, profile) = record(|| {
//!     let xs: Vec<u64> = stage("make", || (0..1000).collect());
//!     stage("sum", || xs.iter().sum::<u64>())
//! });
//! assert_eq!(sum, 499_500);
//! assert_eq!(profile.stages.iter().map(|s| s.name).collect::<Vec<_>>(), ["make", "sum"]);
//! assert!(profile.stages.iter().all(|s| s.calls == 1));
//! ```

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static ENABLED: AtomicBool = AtomicBool::new(false);
/// Stages in the order first seen: (name, total, calls, threads seen at once).
static TABLE: Mutex<Vec<StageTime>> = Mutex::new(Vec::new());
/// One [`record`] at a time.
static RECORDING: Mutex<()> = Mutex::new(());

/// The time spent in one named stage.
#[derive(Debug, Clone, PartialEq)]
pub struct StageTime {
    /// The stage's name, as given to [`stage`].
    pub name: &'static str,
    /// Summed time of every call (thread time when calls overlapped, see [`StageTime::parallel`]).
    pub total: Duration,
    /// How many times the stage ran.
    pub calls: u64,
    /// Whether calls of the stage overlapped in time (it ran on several threads at once).
    pub parallel: bool,
    running: u32,
}

/// What a [`record`] call measured: every stage timed while it ran, in the order first seen, and the
/// wall-clock time of the whole call.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Profile {
    pub stages: Vec<StageTime>,
    pub wall: Duration,
}

impl Profile {
    /// The stage called `name`, if it ran.
    pub fn get(&self, name: &str) -> Option<&StageTime> {
        self.stages.iter().find(|s| s.name == name)
    }

    /// A plain-text table: stage, total seconds, share of the wall time, milliseconds per `per` (a frame, a
    /// render), calls. Thread-time stages are marked with `*`.
    pub fn table(&self, per: Option<(u64, &str)>) -> String {
        let wall = self.wall.as_secs_f64().max(1e-12);
        let mut out = String::new();
        let per_head = per.map_or(String::new(), |(_, unit)| {
            format!("  {:>12}", format!("ms/{unit}"))
        });
        out.push_str(&format!(
            "{:<40} {:>9} {:>7}{per_head} {:>8}\n",
            "stage", "total s", "share", "calls"
        ));
        for s in &self.stages {
            let t = s.total.as_secs_f64();
            let per_col = per.map_or(String::new(), |(n, _)| {
                format!("  {:>12.2}", t * 1e3 / n.max(1) as f64)
            });
            let name = if s.parallel {
                format!("{} *", s.name)
            } else {
                s.name.to_string()
            };
            out.push_str(&format!(
                "{:<40} {:>9.3} {:>6.1}%{per_col} {:>8}\n",
                name,
                t,
                100.0 * t / wall,
                s.calls
            ));
        }
        let per_col = per.map_or(String::new(), |(n, _)| {
            format!("  {:>12.2}", wall * 1e3 / n.max(1) as f64)
        });
        out.push_str(&format!(
            "{:<40} {:>9.3} {:>6.1}%{per_col}\n",
            "wall (all of it)", wall, 100.0
        ));
        if self.stages.iter().any(|s| s.parallel) {
            out.push_str("* ran on several threads at once: its total is thread time\n");
        }
        out
    }
}

/// Runs `f` with stage timing on and returns its result with what the [`stage`] calls inside it measured
/// (on any thread). One recording at a time: a second [`record`] waits for the first.
pub fn record<R>(f: impl FnOnce() -> R) -> (R, Profile) {
    let _one = RECORDING.lock().unwrap_or_else(|e| e.into_inner());
    table().clear();
    ENABLED.store(true, Ordering::SeqCst);
    let start = Instant::now();
    // The flag goes off even if `f` panics.
    struct Off;
    impl Drop for Off {
        fn drop(&mut self) {
            ENABLED.store(false, Ordering::SeqCst);
        }
    }
    let off = Off;
    let r = f();
    let wall = start.elapsed();
    drop(off);
    let stages = std::mem::take(&mut *table());
    (r, Profile { stages, wall })
}

fn table() -> std::sync::MutexGuard<'static, Vec<StageTime>> {
    TABLE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Whether a [`record`] is running.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// Runs `f`, adding its wall time to stage `name` while a [`record`] runs.
#[inline]
pub fn stage<R>(name: &'static str, f: impl FnOnce() -> R) -> R {
    let _timing = StageGuard::new(name);
    f()
}

/// Times stage `name` from its creation until it is dropped (for a block that [`stage`]'s closure cannot
/// hold); inert outside a [`record`].
#[must_use = "the stage ends when the guard is dropped"]
pub struct StageGuard {
    timing: Option<(&'static str, Instant)>,
}

impl StageGuard {
    /// Starts timing stage `name` (nothing when no [`record`] runs).
    #[inline]
    pub fn new(name: &'static str) -> Self {
        if !enabled() {
            return StageGuard { timing: None };
        }
        let mut t = table();
        match t.iter_mut().find(|s| s.name == name) {
            Some(s) => {
                s.running += 1;
                if s.running > 1 {
                    s.parallel = true;
                }
            }
            None => t.push(StageTime {
                name,
                total: Duration::ZERO,
                calls: 0,
                parallel: false,
                running: 1,
            }),
        }
        StageGuard {
            timing: Some((name, Instant::now())),
        }
    }
}

impl Drop for StageGuard {
    fn drop(&mut self) {
        let Some((name, start)) = self.timing else {
            return;
        };
        let took = start.elapsed();
        let mut t = table();
        if let Some(s) = t.iter_mut().find(|s| s.name == name) {
            s.total += took;
            s.calls += 1;
            s.running = s.running.saturating_sub(1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_outside_record_and_parallel_stages_marked() {
        stage("ignored", || ());
        let ((), p) = record(|| {
            stage("a", || std::thread::sleep(Duration::from_millis(20)));
            std::thread::scope(|s| {
                for _ in 0..2 {
                    s.spawn(|| stage("b", || std::thread::sleep(Duration::from_millis(30))));
                }
            });
            stage("a", || ());
        });
        assert!(p.get("ignored").is_none());
        let a = p.get("a").unwrap();
        assert_eq!((a.calls, a.parallel), (2, false));
        assert!(a.total >= Duration::from_millis(20));
        let b = p.get("b").unwrap();
        assert_eq!((b.calls, b.parallel), (2, true));
        assert!(b.total >= Duration::from_millis(60));
        assert!(p.wall >= Duration::from_millis(50));
        let table = p.table(Some((2, "frame")));
        assert!(
            table.contains("b *") && table.contains("ms/frame"),
            "{table}"
        );
        // Nothing is recorded once the recording is over.
        stage("late", || ());
        let ((), q) = record(|| ());
        assert!(q.stages.is_empty());
    }
}
