//! Long work (renders, path previews, LLM requests) off the request threads: a bounded queue in front of a fixed
//! set of worker threads, and the outcome of each job kept for a while so that clients can poll it.
//!
//! A job that finds the queue full is refused at once ([`QueueFull`], HTTP 503), so memory stays bounded however
//! many clients ask; finished jobs beyond [`super::ServeConfig::finished_jobs_kept`] are forgotten, oldest first.

use std::collections::{HashMap, VecDeque};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use serde::Serialize;

/// What a job hands back: JSON for the client and named files (PNG pictures) served beside it.
pub(crate) struct JobOutput {
    pub result: serde_json::Value,
    pub files: Vec<(String, Vec<u8>)>,
}

/// Work to run on a worker: reports progress through [`Progress`], returns its output or a message.
pub(crate) type JobWork = Box<dyn FnOnce(&Progress) -> Result<JobOutput, String> + Send>;

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum JobState {
    Queued,
    Running,
    Done,
    Failed,
}

/// A job as clients see it (`GET /api/jobs/{id}`).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct JobView {
    pub id: u64,
    pub kind: &'static str,
    pub state: JobState,
    /// Jobs ahead of this one: those running and those queued before it (0 once running).
    pub queue_position: usize,
    /// Steps done and in all (0 of 0: no steps known yet), and what is being done.
    pub progress: ProgressView,
    /// Seconds since the job was submitted.
    pub elapsed_s: f64,
    /// Seconds the job ran (once finished).
    pub run_s: Option<f64>,
    pub error: Option<String>,
    pub result: Option<serde_json::Value>,
    /// Names under `/api/jobs/{id}/files/`.
    pub files: Vec<String>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub(crate) struct ProgressView {
    pub done: usize,
    pub total: usize,
    pub what: String,
}

struct JobRecord {
    kind: &'static str,
    state: JobState,
    progress: ProgressView,
    submitted: Instant,
    started: Option<Instant>,
    finished: Option<Instant>,
    error: Option<String>,
    result: Option<serde_json::Value>,
    files: Vec<(String, Vec<u8>)>,
}

struct Inner {
    next_id: u64,
    jobs: HashMap<u64, JobRecord>,
    /// Queued job ids, oldest first.
    queue: VecDeque<u64>,
    /// Finished job ids, oldest first.
    finished: VecDeque<u64>,
    kept: usize,
}

/// Why a job was not queued.
#[derive(Debug)]
pub(crate) enum SubmitError {
    /// The queue is full: the request should be retried later.
    Full { capacity: usize },
    /// The workers are gone (the server is stopping).
    Stopped,
}

/// Progress of one running job.
pub(crate) struct Progress {
    id: u64,
    inner: Arc<Mutex<Inner>>,
}

impl Progress {
    /// `done` of `total` steps, doing `what`.
    pub fn set(&self, done: usize, total: usize, what: &str) {
        if let Some(job) = lock(&self.inner).jobs.get_mut(&self.id) {
            job.progress = ProgressView {
                done,
                total,
                what: what.to_string(),
            };
        }
    }
}

/// The bounded queue and its workers.
pub(crate) struct Jobs {
    inner: Arc<Mutex<Inner>>,
    sender: SyncSender<(u64, JobWork)>,
    capacity: usize,
}

fn lock(inner: &Mutex<Inner>) -> MutexGuard<'_, Inner> {
    // A worker that panicked while holding the lock left consistent records (each update is one assignment).
    inner.lock().unwrap_or_else(|e| e.into_inner())
}

impl Jobs {
    /// `workers` threads behind a queue of `capacity` waiting jobs; the last `kept` finished jobs stay readable.
    pub fn start(workers: usize, capacity: usize, kept: usize) -> Self {
        let inner = Arc::new(Mutex::new(Inner {
            next_id: 1,
            jobs: HashMap::new(),
            queue: VecDeque::new(),
            finished: VecDeque::new(),
            kept: kept.max(1),
        }));
        let (sender, receiver) = sync_channel::<(u64, JobWork)>(capacity);
        let receiver = Arc::new(Mutex::new(receiver));
        for w in 0..workers.max(1) {
            let receiver = receiver.clone();
            let inner = inner.clone();
            std::thread::Builder::new()
                .name(format!("lernr-serve-worker-{w}"))
                .spawn(move || loop {
                    let next = receiver.lock().unwrap_or_else(|e| e.into_inner()).recv();
                    let Ok((id, work)) = next else { return };
                    {
                        let mut g = lock(&inner);
                        g.queue.retain(|&q| q != id);
                        if let Some(job) = g.jobs.get_mut(&id) {
                            job.state = JobState::Running;
                            job.started = Some(Instant::now());
                        }
                    }
                    let progress = Progress {
                        id,
                        inner: inner.clone(),
                    };
                    // A panic is a bug in lernr: the hook prints it, the job fails, the server goes on.
                    let outcome =
                        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(&progress)))
                            .unwrap_or_else(|_| {
                                Err("internal error (a bug in lernr; the server log has it)".into())
                            });
                    let mut g = lock(&inner);
                    if let Some(job) = g.jobs.get_mut(&id) {
                        job.finished = Some(Instant::now());
                        match outcome {
                            Ok(out) => {
                                job.state = JobState::Done;
                                job.result = Some(out.result);
                                job.files = out.files;
                            }
                            Err(msg) => {
                                job.state = JobState::Failed;
                                job.error = Some(msg);
                            }
                        }
                    }
                    g.finished.push_back(id);
                    while g.finished.len() > g.kept {
                        if let Some(old) = g.finished.pop_front() {
                            g.jobs.remove(&old);
                        }
                    }
                })
                .expect("spawning a worker thread");
        }
        Jobs {
            inner,
            sender,
            capacity,
        }
    }

    /// Queues `work`; its id, or [`SubmitError::Full`] when `capacity` jobs already wait.
    pub fn submit(&self, kind: &'static str, work: JobWork) -> Result<u64, SubmitError> {
        let mut g = lock(&self.inner);
        let id = g.next_id;
        let full = SubmitError::Full {
            capacity: self.capacity,
        };
        if g.queue.len() >= self.capacity {
            return Err(full);
        }
        match self.sender.try_send((id, work)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => return Err(full),
            Err(TrySendError::Disconnected(_)) => return Err(SubmitError::Stopped),
        }
        g.next_id += 1;
        g.queue.push_back(id);
        g.jobs.insert(
            id,
            JobRecord {
                kind,
                state: JobState::Queued,
                progress: ProgressView::default(),
                submitted: Instant::now(),
                started: None,
                finished: None,
                error: None,
                result: None,
                files: Vec::new(),
            },
        );
        Ok(id)
    }

    /// The job as clients see it, or `None` when it is unknown or forgotten.
    pub fn view(&self, id: u64) -> Option<JobView> {
        let g = lock(&self.inner);
        let job = g.jobs.get(&id)?;
        let queue_position = match g.queue.iter().position(|&q| q == id) {
            Some(ahead) => {
                ahead
                    + g.jobs
                        .values()
                        .filter(|j| j.state == JobState::Running)
                        .count()
            }
            None => 0,
        };
        Some(JobView {
            id,
            kind: job.kind,
            state: job.state,
            queue_position,
            progress: job.progress.clone(),
            elapsed_s: job.submitted.elapsed().as_secs_f64(),
            run_s: match (job.started, job.finished) {
                (Some(a), Some(b)) => Some((b - a).as_secs_f64()),
                _ => None,
            },
            error: job.error.clone(),
            result: job.result.clone(),
            files: job.files.iter().map(|(n, _)| n.clone()).collect(),
        })
    }

    /// A file of a finished job.
    pub fn file(&self, id: u64, name: &str) -> Option<Vec<u8>> {
        let g = lock(&self.inner);
        g.jobs
            .get(&id)?
            .files
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, b)| b.clone())
    }

    /// Jobs waiting, jobs running, and the queue's capacity.
    pub fn load(&self) -> (usize, usize, usize) {
        let g = lock(&self.inner);
        let running = g
            .jobs
            .values()
            .filter(|j| j.state == JobState::Running)
            .count();
        (g.queue.len(), running, self.capacity)
    }
}
