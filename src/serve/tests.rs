//! The job queue's bounds and bookkeeping, and the HTTP status of each kind of library error.

use std::sync::mpsc::channel;
use std::time::{Duration, Instant};

use super::jobs::{JobOutput, JobState, Jobs};
use crate::core::error::Error;

fn output(tag: &str) -> Result<JobOutput, String> {
    Ok(JobOutput {
        result: serde_json::json!({ "tag": tag }),
        files: vec![(format!("{tag}.png"), vec![1, 2, 3])],
    })
}

fn wait(jobs: &Jobs, id: u64) -> super::jobs::JobView {
    let t0 = Instant::now();
    loop {
        let v = jobs.view(id).expect("the job is known");
        if matches!(v.state, JobState::Done | JobState::Failed) {
            return v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "job {id} stuck: {v:?}"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_full_queue_refuses_jobs_and_frees_up_as_they_run() {
    let jobs = Jobs::start(1, 2, 16);
    let (release, gate) = channel::<()>();
    let (started_tx, started) = channel::<()>();
    // The first job holds the worker until released; two more wait; a fourth finds the queue full.
    let first = jobs
        .submit(
            "test",
            Box::new(move |p| {
                p.set(1, 4, "holding");
                started_tx.send(()).unwrap();
                gate.recv().unwrap();
                output("first")
            }),
        )
        .unwrap();
    started.recv_timeout(Duration::from_secs(10)).unwrap();
    let running = jobs.view(first).unwrap();
    assert_eq!(running.state, JobState::Running);
    assert_eq!((running.progress.done, running.progress.total), (1, 4));
    assert_eq!(running.progress.what, "holding");
    let second = jobs.submit("test", Box::new(|_| output("second"))).unwrap();
    let third = jobs.submit("test", Box::new(|_| output("third"))).unwrap();
    // Positions count the running job ahead too.
    assert_eq!(jobs.view(second).unwrap().queue_position, 1);
    assert_eq!(jobs.view(third).unwrap().queue_position, 2);
    assert_eq!(jobs.view(third).unwrap().state, JobState::Queued);
    let full = jobs
        .submit("test", Box::new(|_| output("fourth")))
        .unwrap_err();
    assert!(
        matches!(full, super::jobs::SubmitError::Full { capacity: 2 }),
        "{full:?}"
    );
    assert_eq!(jobs.load(), (2, 1, 2));
    release.send(()).unwrap();
    for (id, tag) in [(first, "first"), (second, "second"), (third, "third")] {
        let v = wait(&jobs, id);
        assert_eq!(v.state, JobState::Done);
        assert_eq!(v.result.unwrap()["tag"], tag);
        assert_eq!(v.files, vec![format!("{tag}.png")]);
        assert!(v.run_s.is_some());
        assert_eq!(jobs.file(id, &format!("{tag}.png")), Some(vec![1, 2, 3]));
        assert_eq!(jobs.file(id, "other.png"), None);
    }
    // Room again.
    let fifth = jobs.submit("test", Box::new(|_| output("fifth"))).unwrap();
    assert_eq!(wait(&jobs, fifth).state, JobState::Done);
}

#[test]
fn failed_and_panicking_jobs_are_reported_and_the_worker_goes_on() {
    let jobs = Jobs::start(1, 4, 16);
    let failed = jobs
        .submit("test", Box::new(|_| Err("no path: a wall".into())))
        .unwrap();
    let panicked = jobs
        .submit("test", Box::new(|_| panic!("a bug in a job")))
        .unwrap();
    let fine = jobs.submit("test", Box::new(|_| output("fine"))).unwrap();
    let v = wait(&jobs, failed);
    assert_eq!(v.state, JobState::Failed);
    assert_eq!(v.error.as_deref(), Some("no path: a wall"));
    let v = wait(&jobs, panicked);
    assert_eq!(v.state, JobState::Failed);
    assert!(v.error.unwrap().contains("internal error"));
    assert_eq!(wait(&jobs, fine).state, JobState::Done);
}

#[test]
fn only_the_last_finished_jobs_are_kept() {
    let jobs = Jobs::start(1, 8, 2);
    let ids: Vec<u64> = (0..3)
        .map(|k| {
            jobs.submit("test", Box::new(move |_| output(&format!("job{k}"))))
                .unwrap()
        })
        .collect();
    // Finished in order: waiting for the last means the others are done.
    let t0 = Instant::now();
    while jobs.view(ids[2]).map(|v| v.state) != Some(JobState::Done) {
        assert!(t0.elapsed() < Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(jobs.view(ids[0]).is_none(), "the oldest is forgotten");
    assert!(jobs.view(ids[1]).is_some() && jobs.view(ids[2]).is_some());
}

#[test]
fn request_errors_are_4xx_and_lernr_failures_5xx() {
    use axum::http::StatusCode;
    use axum::response::IntoResponse;
    let status = |e: Error| super::api::ApiError::from(e).into_response().status();
    assert_eq!(
        status(Error::Input("empty".into())),
        StatusCode::BAD_REQUEST
    );
    assert_eq!(status(Error::Pose("nan".into())), StatusCode::BAD_REQUEST);
    assert_eq!(
        status(Error::Unreachable("a wall".into())),
        StatusCode::UNPROCESSABLE_ENTITY
    );
    assert_eq!(status(Error::NoVlChannels), StatusCode::CONFLICT);
    assert_eq!(
        status(Error::Input("x".into()).context("planning to \"bed\"")),
        StatusCode::BAD_REQUEST
    );
    assert_eq!(status(Error::Llm("down".into())), StatusCode::BAD_GATEWAY);
    assert_eq!(
        status(Error::Serialization("x".into())),
        StatusCode::INTERNAL_SERVER_ERROR
    );
}

#[test]
fn only_loopback_host_names_pass_the_rebinding_guard() {
    use super::api::is_loopback_host;
    for ok in [
        "localhost",
        "localhost:8080",
        "127.0.0.1:8080",
        "127.0.0.2",
        "[::1]:8080",
        "LOCALHOST",
    ] {
        assert!(is_loopback_host(ok), "{ok}");
    }
    for bad in [
        "",
        "evil.example",
        "evil.example:8080",
        "192.168.1.4:8080",
        "localhost.evil.example",
        "[::2]:80",
    ] {
        assert!(!is_loopback_host(bad), "{bad}");
    }
}
