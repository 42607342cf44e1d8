//! The store's writes, off the deciding thread: one writer thread owns the
//! database and applies them in the order they were issued.
//!
//! The hub decides under the core lock, in a pose callback or the service
//! loop. A state change or a goal reached is written on every such path,
//! and a SQLite commit can take milliseconds or more when the disk is busy
//! (a WAL checkpoint syncs the file). So the hub only issues a change
//! ([`Journal::update`], [`Journal::forget`]), numbered in issue order, and
//! goes on; the writer commits it and then advances [`Journal::written`]
//! past its number.
//!
//! "Written before announced" holds per robot: the messages a decision
//! returns for a robot are stamped with the number of the last write issued
//! for that robot's tasks when they are queued, and the robot's lane puts
//! a message only once [`Journal::written`] has reached its stamp
//! ([`written_up_to`]). A slow disk delays the messages of the robots whose
//! changes wait for it; it never holds the lock, a pose callback, a query
//! or another robot.
//!
//! An accept is the exception on purpose: a task that cannot be stored is
//! refused, so [`Journal::insert`] waits for its own commit (and the writes
//! issued before it) before the accept is answered.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use gracenav_proto::TaskId;
use tokio::sync::watch;

use super::{Store, StoreError, StoredTask};

/// A write, numbered in issue order.
enum Job {
    Insert(StoredTask, mpsc::SyncSender<Result<(), StoreError>>),
    Update(StoredTask),
    Forget(Vec<TaskId>),
    /// Hold the writer until the sender goes: a disk that stalls.
    #[cfg(test)]
    Stall(mpsc::Receiver<()>),
}

/// The store behind its writer thread.
#[derive(Debug)]
pub struct Journal {
    /// `None` only while dropping, so the writer sees the queue close.
    jobs: Option<mpsc::Sender<(u64, Job)>>,
    /// The number of the last write issued.
    issued: AtomicU64,
    /// The number of the last write done (committed, or failed and logged).
    written: watch::Receiver<u64>,
    writer: Option<JoinHandle<()>>,
    path: String,
}

impl Journal {
    /// Hand `store` to a writer thread of its own.
    pub fn new(store: Store) -> Result<Journal, StoreError> {
        let path = store.path().to_owned();
        let (jobs, queue) = mpsc::channel();
        let (done, written) = watch::channel(0);
        let writer = std::thread::Builder::new()
            .name("navd-store".to_owned())
            .spawn(move || write(store, queue, done))
            .map_err(|e| StoreError::Writer {
                path: path.clone(),
                why: e.to_string(),
            })?;
        Ok(Journal {
            jobs: Some(jobs),
            issued: AtomicU64::new(0),
            written,
            writer: Some(writer),
            path,
        })
    }

    /// The file it is kept in (`:memory:` for none).
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Store a newly accepted task; returns its number once it is
    /// committed (after every write issued before it) and
    /// [`Journal::written`] has passed it.
    pub fn insert(&self, task: &StoredTask) -> Result<u64, StoreError> {
        let (reply, answer) = mpsc::sync_channel(1);
        let n = self.issue(Job::Insert(task.clone(), reply));
        let stored = answer.recv().unwrap_or_else(|_| {
            Err(StoreError::Writer {
                path: self.path.clone(),
                why: "it stopped (a bug); see the log".to_owned(),
            })
        });
        stored.map(|()| n)
    }

    /// Store what changed in a task; returns its number at once. A write
    /// that fails is logged by the writer, not undone: the robot has
    /// already moved on, and memory stays the truth for this run.
    pub fn update(&self, task: &StoredTask) -> u64 {
        self.issue(Job::Update(task.clone()))
    }

    /// Delete tasks navd no longer remembers; returns at once.
    pub fn forget(&self, tasks: Vec<TaskId>) {
        if !tasks.is_empty() {
            self.issue(Job::Forget(tasks));
        }
    }

    /// The number of the last write issued: a message stamped with it
    /// announces only what is written once [`Journal::written`] reaches it.
    pub fn issued(&self) -> u64 {
        self.issued.load(Ordering::Acquire)
    }

    /// The number of the last write done, as it advances.
    pub fn written(&self) -> watch::Receiver<u64> {
        self.written.clone()
    }

    /// Hold the writer until the returned sender is dropped.
    #[cfg(test)]
    pub fn stall(&self) -> mpsc::Sender<()> {
        let (hold, held) = mpsc::channel();
        self.issue(Job::Stall(held));
        hold
    }

    /// Queue `job` under the next number, which it returns.
    fn issue(&self, job: Job) -> u64 {
        let n = self.issued.fetch_add(1, Ordering::AcqRel) + 1;
        let sent = self.jobs.as_ref().is_some_and(|jobs| jobs.send((n, job)).is_ok());
        if !sent {
            // Only if the writer panicked; what it was to write is lost.
            tracing::error!(database = %self.path, "the store's writer is gone: a change was not stored");
        }
        n
    }
}

impl Drop for Journal {
    /// Every write issued is done before the journal is gone.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(writer) = self.writer.take() {
            let _ = writer.join();
        }
    }
}

/// The writer: each job in turn, then `done` past its number (an insert's
/// answer after that, so that its messages need not wait).
fn write(store: Store, queue: mpsc::Receiver<(u64, Job)>, done: watch::Sender<u64>) {
    // Issued under the core lock, so in order; the max keeps the mark from
    // going back should two ever race.
    let advance = |n: u64| done.send_modify(|w| *w = (*w).max(n));
    for (n, job) in queue {
        match job {
            Job::Insert(task, reply) => {
                let stored = store.insert(&task);
                advance(n);
                let _ = reply.send(stored);
                continue;
            }
            Job::Update(task) => {
                if let Err(e) = store.update(&task) {
                    tracing::error!(task = %task.status.task, error = %e, "cannot store a task's change");
                }
            }
            Job::Forget(tasks) => {
                if let Err(e) = store.forget(&tasks) {
                    tracing::error!(error = %e, "cannot delete forgotten tasks from the store");
                }
            }
            #[cfg(test)]
            Job::Stall(held) => {
                let _ = held.recv();
            }
        }
        advance(n);
    }
}

/// Wait until `written` has reached `stamp`: at once if it has. A writer
/// that is gone (it panicked) waits for nothing.
pub async fn written_up_to(written: &mut watch::Receiver<u64>, stamp: u64) {
    if *written.borrow() < stamp {
        let _ = written.wait_for(|&w| w >= stamp).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::store::tests::task;
    use gracenav_proto::TaskState;

    /// A journal on a new database file in `dir`, and the file.
    fn journal_in(dir: &tempfile::TempDir) -> (Journal, std::path::PathBuf) {
        let path = dir.path().join("tasks.db");
        (Journal::new(Store::open(&path).unwrap()).unwrap(), path)
    }

    #[test]
    fn a_stalled_disk_holds_no_caller_and_the_writes_land_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let (journal, path) = journal_in(&dir);
        let mut t = task(1, TaskState::Running);
        journal.insert(&t).unwrap();
        let stall = journal.stall();
        // While the disk stalls, changes are issued at once, none written.
        t.status.state = TaskState::Paused;
        journal.update(&t);
        t.status.state = TaskState::Done;
        let stamp = journal.update(&t);
        assert_eq!(stamp, 4, "an insert, the stall and two updates");
        assert_eq!(journal.issued(), stamp);
        let mut written = journal.written();
        assert!(*written.borrow() < stamp, "nothing past the stall is written yet");
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let waited = runtime.block_on(async {
            tokio::time::timeout(
                std::time::Duration::from_millis(50),
                written_up_to(&mut written, stamp),
            )
            .await
        });
        assert!(
            waited.is_err(),
            "a message stamped after the updates waits for them"
        );
        drop(stall);
        runtime.block_on(written_up_to(&mut written, stamp));
        assert_eq!(*written.borrow(), stamp);
        drop(journal);
        let loaded = Store::open(&path).unwrap().load().unwrap();
        assert_eq!(loaded.tasks, vec![t], "the last change issued is the one stored");
    }

    #[test]
    fn a_dropped_journal_first_does_what_was_issued() {
        let dir = tempfile::tempdir().unwrap();
        let (journal, path) = journal_in(&dir);
        let mut kept = task(1, TaskState::Running);
        let gone = task(2, TaskState::Done);
        journal.insert(&kept).unwrap();
        journal.insert(&gone).unwrap();
        let stall = journal.stall();
        kept.status.state = TaskState::Done;
        journal.update(&kept);
        journal.forget(vec![gone.status.task.clone()]);
        drop(stall);
        drop(journal);
        let loaded = Store::open(&path).unwrap().load().unwrap();
        assert_eq!(loaded.tasks, vec![kept]);
    }
}
