//! The engine worker: a thread that owns the model (through a [`Backend`]), takes jobs over a
//! bounded channel and streams events back, so the UI never waits on the engine.
//!
//! - Commands in: a job (load a shape, run an edit: whatever the backend's request type is),
//!   or shutdown. Cancel is a flag the running job polls once per optimisation step
//!   ([`JobContext::check_cancelled`]), so it takes effect within one step.
//! - Events out: progress (step, loss, optional preview mesh), done (the backend's output
//!   type: for the edit engine the shape itself, [`crate::edit::ShapeState`]), cancelled, failed (the error in words). Progress is dropped rather than blocking when the
//!   UI is behind (the next one supersedes it); final events always arrive.
//! - A panic inside a job becomes a failed event and the worker keeps serving.
//! - After every event the wake-up callback runs (the UI passes `ctx.request_repaint()`).

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use crate::geometry::TriMesh;
use crate::{Error, Result};

/// Identifies one submitted job.
pub type JobId = u64;

/// Capacity of the command and event channels.
pub const CHANNEL_CAPACITY: usize = 16;

/// Events from the worker to the UI; `O` is what a finished job produces.
#[derive(Clone, Debug)]
pub enum Event<O> {
    /// A job made a step.
    Progress {
        /// The job.
        job: JobId,
        /// Step number (1-based).
        step: usize,
        /// Steps at most.
        max_steps: usize,
        /// The optimisation loss after this step.
        loss: f32,
        /// A preview of the shape after this step, if the job makes one.
        preview: Option<Arc<TriMesh>>,
    },
    /// A job finished.
    Done {
        /// The job.
        job: JobId,
        /// What it produced.
        output: O,
    },
    /// A job stopped because it was cancelled.
    Cancelled {
        /// The job.
        job: JobId,
    },
    /// A job failed (or panicked); the worker keeps serving.
    Failed {
        /// The job.
        job: JobId,
        /// What went wrong, in words.
        error: String,
    },
}

/// The engine side of the worker: runs one request at a time on the worker thread.
pub trait Backend: Send + 'static {
    /// What a job asks for (e.g. load this file, apply this edit).
    type Request: Send + 'static;
    /// What a finished job produces (e.g. the edited shape).
    type Output: Send + 'static;
    /// Runs a job, reporting progress and polling for cancellation through `ctx`.
    fn run(
        &mut self,
        request: Self::Request,
        ctx: &JobContext<Self::Output>,
    ) -> Result<Self::Output>;
}

/// The running job's link back to the UI.
pub struct JobContext<O> {
    job: JobId,
    cancel: Arc<AtomicBool>,
    events: SyncSender<Event<O>>,
    wake: Arc<dyn Fn() + Send + Sync>,
}

impl<O> JobContext<O> {
    /// The job's id.
    pub fn job(&self) -> JobId {
        self.job
    }

    /// True once the UI asked to cancel this job.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// `Err(Error::Cancelled)` once the UI asked to cancel: call it once per step.
    pub fn check_cancelled(&self) -> Result<()> {
        if self.is_cancelled() {
            Err(Error::Cancelled)
        } else {
            Ok(())
        }
    }

    /// Reports a step; dropped (not blocking) when the UI has not read the earlier ones yet.
    pub fn progress(
        &self,
        step: usize,
        max_steps: usize,
        loss: f32,
        preview: Option<Arc<TriMesh>>,
    ) {
        let event = Event::Progress {
            job: self.job,
            step,
            max_steps,
            loss,
            preview,
        };
        match self.events.try_send(event) {
            Ok(()) => (self.wake)(),
            Err(TrySendError::Full(_)) => tracing::debug!(job = self.job, "progress dropped"),
            Err(TrySendError::Disconnected(_)) => {}
        }
    }
}

enum Command<R> {
    Run { job: JobId, request: R },
    Shutdown,
}

/// The UI's handle on the worker thread.
pub struct Worker<R: Send + 'static, O: Send + 'static> {
    commands: SyncSender<Command<R>>,
    events: Receiver<Event<O>>,
    cancel: Arc<AtomicBool>,
    next_job: AtomicU64,
    thread: Option<JoinHandle<()>>,
}

impl<R: Send + 'static, O: Send + 'static> Worker<R, O> {
    /// Starts the worker thread around `backend`; `wake` runs after every event.
    pub fn spawn<B: Backend<Request = R, Output = O>>(
        mut backend: B,
        wake: impl Fn() + Send + Sync + 'static,
    ) -> Result<Self> {
        let (commands, command_rx) = sync_channel::<Command<R>>(CHANNEL_CAPACITY);
        let (event_tx, events) = sync_channel::<Event<O>>(CHANNEL_CAPACITY);
        let cancel = Arc::new(AtomicBool::new(false));
        let wake: Arc<dyn Fn() + Send + Sync> = Arc::new(wake);
        let cancel_flag = cancel.clone();
        let thread = std::thread::Builder::new()
            .name("cns-engine".into())
            .spawn(move || {
                while let Ok(Command::Run { job, request }) = command_rx.recv() {
                    let ctx = JobContext {
                        job,
                        cancel: cancel_flag.clone(),
                        events: event_tx.clone(),
                        wake: wake.clone(),
                    };
                    // On a rayon worker, so the job's kernels start in place (`threads::on_pool`).
                    let outcome = catch_unwind(AssertUnwindSafe(|| {
                        crate::threads::on_pool(|| backend.run(request, &ctx))
                    }));
                    let event = match outcome {
                        Ok(Ok(output)) => Event::Done { job, output },
                        Ok(Err(Error::Cancelled)) => Event::Cancelled { job },
                        Ok(Err(e)) => Event::Failed {
                            job,
                            error: e.to_string(),
                        },
                        Err(panic) => Event::Failed {
                            job,
                            error: format!("the engine crashed: {}", panic_message(&panic)),
                        },
                    };
                    if event_tx.send(event).is_err() {
                        break;
                    }
                    wake();
                }
            })
            .map_err(|e| Error::Invalid(format!("could not start the engine thread: {e}")))?;
        Ok(Self {
            commands,
            events,
            cancel,
            next_job: AtomicU64::new(1),
            thread: Some(thread),
        })
    }

    /// Queues a job; returns its id. Fails when the worker has stopped or its queue is full.
    pub fn submit(&self, request: R) -> Result<JobId> {
        let job = self.next_job.fetch_add(1, Ordering::Relaxed);
        self.cancel.store(false, Ordering::Relaxed);
        self.commands
            .try_send(Command::Run { job, request })
            .map_err(|e| match e {
                TrySendError::Full(_) => {
                    Error::Invalid("the engine is busy: too many queued jobs".into())
                }
                TrySendError::Disconnected(_) => {
                    Error::Invalid("the engine thread has stopped".into())
                }
            })?;
        Ok(job)
    }

    /// Asks the running job to stop at its next step.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// The next event, if one is waiting.
    pub fn try_recv(&self) -> Option<Event<O>> {
        self.events.try_recv().ok()
    }

    /// Waits up to `timeout` for the next event.
    pub fn recv_timeout(&self, timeout: std::time::Duration) -> Option<Event<O>> {
        self.events.recv_timeout(timeout).ok()
    }

    /// Cancels the running job, stops the thread and waits for it.
    pub fn shutdown(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.cancel();
        let _ = self.commands.send(Command::Shutdown);
        // Drain events so a worker blocked on a full event channel can finish.
        while self.events.try_recv().is_ok() {}
        if let Some(thread) = self.thread.take() {
            while !thread.is_finished() {
                while self.events.try_recv().is_ok() {}
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            let _ = thread.join();
        }
    }
}

impl<R: Send + 'static, O: Send + 'static> Drop for Worker<R, O> {
    fn drop(&mut self) {
        self.stop();
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;
    use std::time::Duration;

    /// Runs `steps` steps of 5 ms; panics on request.
    struct Fake {
        steps_run: Arc<AtomicUsize>,
    }

    enum Job {
        Steps(usize),
        Panic,
        Fail,
    }

    impl Backend for Fake {
        type Request = Job;
        type Output = usize;
        fn run(&mut self, request: Job, ctx: &JobContext<usize>) -> Result<usize> {
            match request {
                Job::Panic => panic!("boom"),
                Job::Fail => Err(Error::Invalid("bad edit".into())),
                Job::Steps(n) => {
                    for step in 1..=n {
                        ctx.check_cancelled()?;
                        std::thread::sleep(Duration::from_millis(5));
                        self.steps_run.fetch_add(1, Ordering::SeqCst);
                        ctx.progress(step, n, 1.0 / step as f32, None);
                    }
                    Ok(n)
                }
            }
        }
    }

    fn wait_final(w: &Worker<Job, usize>) -> Event<usize> {
        loop {
            match w
                .recv_timeout(Duration::from_secs(10))
                .expect("an event in time")
            {
                Event::Progress { .. } => continue,
                other => return other,
            }
        }
    }

    #[test]
    fn streams_progress_then_done_and_wakes() {
        let wakes = Arc::new(AtomicUsize::new(0));
        let w = wakes.clone();
        let worker = Worker::spawn(
            Fake {
                steps_run: Arc::default(),
            },
            move || {
                w.fetch_add(1, Ordering::SeqCst);
            },
        )
        .expect("spawns");
        let job = worker.submit(Job::Steps(3)).expect("submits");
        let mut progress = 0;
        let done = loop {
            match worker.recv_timeout(Duration::from_secs(10)).expect("event") {
                Event::Progress { job: j, .. } => {
                    assert_eq!(j, job);
                    progress += 1;
                }
                other => break other,
            }
        };
        assert!(progress >= 1);
        let Event::Done { job: j, output } = done else {
            panic!("expected done, got {done:?}");
        };
        assert_eq!(j, job);
        assert_eq!(output, 3);
        assert!(wakes.load(Ordering::SeqCst) >= 2);
        worker.shutdown();
    }

    #[test]
    fn cancel_stops_within_one_step() {
        let steps = Arc::new(AtomicUsize::new(0));
        let worker = Worker::spawn(
            Fake {
                steps_run: steps.clone(),
            },
            || {},
        )
        .expect("spawns");
        let job = worker.submit(Job::Steps(10_000)).expect("submits");
        // Wait for the first step, then cancel.
        loop {
            if let Some(Event::Progress { .. }) = worker.recv_timeout(Duration::from_secs(10)) {
                break;
            }
        }
        worker.cancel();
        let at_cancel = steps.load(Ordering::SeqCst);
        let event = wait_final(&worker);
        assert!(
            matches!(event, Event::Cancelled { job: j } if j == job),
            "{event:?}"
        );
        // The step in flight may finish; no further step starts.
        assert!(steps.load(Ordering::SeqCst) <= at_cancel + 1);
    }

    #[test]
    fn survives_a_panicking_and_a_failing_job() {
        let worker = Worker::spawn(
            Fake {
                steps_run: Arc::default(),
            },
            || {},
        )
        .expect("spawns");
        worker.submit(Job::Panic).expect("submits");
        let Event::Failed { error, .. } = wait_final(&worker) else {
            panic!("expected failure");
        };
        assert!(error.contains("boom"), "{error}");
        worker.submit(Job::Fail).expect("submits");
        let Event::Failed { error, .. } = wait_final(&worker) else {
            panic!("expected failure");
        };
        assert!(error.contains("bad edit"));
        worker.submit(Job::Steps(2)).expect("still serving");
        assert!(matches!(wait_final(&worker), Event::Done { .. }));
    }
}
