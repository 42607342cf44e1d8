//! The task database: every accepted task, its state, progress and times in
//! one SQLite file, so a navd killed at any moment (SIGKILL, OOM, a panic)
//! and restarted resumes what it had accepted, under the same ids.
//!
//! The store is synchronous and small on purpose: one prepared statement
//! per accept, state change or goal reached (never per pose), each in its
//! own transaction, tens of microseconds (see the write latency test
//! below). The hub does not call it directly: its writes go through the
//! [`Journal`], whose thread owns the database, so a commit that stalls on
//! the disk holds no lock and no callback.
//!
//! Durability: WAL journal with `synchronous = NORMAL`. A commit is in the
//! WAL file (the OS page cache) before the call returns, so it survives the
//! process being killed, which is what navd must survive; only a power loss
//! or kernel crash of the navd host can roll back the last commits, never
//! corrupt the file. `FULL` would add an fsync to every accept and state
//! change (milliseconds on a disk) on the reactor, for a host crash after
//! which the robots have stopped anyway and are given their tasks again.
//!
//! The file is opened in exclusive locking mode: a second navd on the same
//! database fails at startup instead of both resuming the same tasks.

use std::path::Path;
use std::time::Duration;

use gracenav_proto::{
    decode_with, encode, ErrorCode, Limits, Progress, ProtoError, RobotId, TaskId, TaskState, TaskStatus,
    TaskSubmit, TaskTimes,
};
use rusqlite::{params, Connection, OptionalExtension, Row};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// The version of the tables below; a database written by a newer navd is
/// refused rather than misread. Bump it with a migration in [`migrate`].
///
/// - 1: submits stored as protocol schema 1.
/// - 2: submits stored as protocol schema 2, which added obstacles and two
///   event kinds; a submit's form did not change, so a version 1 database
///   is migrated by rewriting each submit's `schema`.
pub const SCHEMA_VERSION: i64 = 2;

/// The tables. `seq` is the number in the task id `t<seq>`; AUTOINCREMENT
/// keeps it from ever being handed out again, even after rows are deleted.
const SCHEMA: &str = "
CREATE TABLE schema_version (version INTEGER NOT NULL);
CREATE TABLE tasks (
    seq           INTEGER PRIMARY KEY AUTOINCREMENT,
    id            TEXT    NOT NULL UNIQUE,
    robot         TEXT    NOT NULL,
    submit        TEXT    NOT NULL,
    state         TEXT    NOT NULL,
    goal_index    INTEGER NOT NULL,
    loop_index    INTEGER NOT NULL,
    error_code    TEXT,
    error_message TEXT,
    accepted_at   REAL    NOT NULL,
    start_at      REAL,
    started_at    REAL,
    ended_at      REAL
);
";

/// A previous navd still releasing the file (a restart under systemd) gets
/// this long; a navd that keeps running is reported as holding it.
const LOCK_WAIT: Duration = Duration::from_secs(2);

/// What can go wrong with the task database; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file cannot be opened or is not a SQLite database.
    #[error("cannot open the task database {path}: {error}")]
    Open {
        /// The database file.
        path: String,
        /// What SQLite said (in the message, not as a source: SQLite's own
        /// chain only repeats it).
        error: rusqlite::Error,
    },
    /// Another process (another navd) holds the file.
    #[error("the task database {path} is in use by another process (another navd?)")]
    Locked {
        /// The database file.
        path: String,
    },
    /// SQLite's integrity check failed.
    #[error("the task database {path} is corrupt: {report}")]
    Corrupt {
        /// The database file.
        path: String,
        /// The first lines of `PRAGMA quick_check`.
        report: String,
    },
    /// SQLite kept another journal mode than WAL.
    #[error("the task database {path} cannot use a WAL journal (journal mode {mode})")]
    NoWal {
        /// The database file.
        path: String,
        /// The mode SQLite kept.
        mode: String,
    },
    /// The file holds tables, but not navd's.
    #[error("{path} is not a navd task database: {why}")]
    Foreign {
        /// The database file.
        path: String,
        /// What is missing.
        why: &'static str,
    },
    /// Written by a navd with a newer table layout.
    #[error("the task database {path} has schema version {found}, newer than this navd's {SCHEMA_VERSION}: run a newer navd or use another database")]
    NewerSchema {
        /// The database file.
        path: String,
        /// The version found.
        found: i64,
    },
    /// A read or write failed.
    #[error("task database {path}: {error}")]
    Sql {
        /// The database file.
        path: String,
        /// What SQLite said.
        error: rusqlite::Error,
    },
    /// The journal's writer thread cannot be started, or is gone (it
    /// panicked): nothing more can be written.
    #[error("task database {path}: no writer: {why}")]
    Writer {
        /// The database file.
        path: String,
        /// Why.
        why: String,
    },
    /// A row that does not decode (edited by hand, or a bug).
    #[error("task database {path}: task {task}: {why}")]
    BadRow {
        /// The database file.
        path: String,
        /// The row's task id.
        task: String,
        /// What is wrong with it.
        why: String,
    },
}

/// One task as stored: the request as accepted and where it stands.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredTask {
    /// The number in its id `t<seq>`.
    pub seq: u64,
    /// The request, as accepted.
    pub submit: TaskSubmit,
    /// Id, robot, state, `goal_index` and `loop_index` (the to-go fields are
    /// not stored: they are recomputed while it runs), times, and the error
    /// if failed.
    pub status: TaskStatus,
}

/// What a database holds at startup.
#[derive(Debug)]
pub struct Loaded {
    /// Every stored task, oldest first.
    pub tasks: Vec<StoredTask>,
    /// The first task number never handed out.
    pub next_seq: u64,
}

/// The open task database.
#[derive(Debug)]
pub struct Store {
    // Not Sync: one thread (the journal's writer) uses it.
    conn: Connection,
    path: String,
}

impl Store {
    /// Open (or create) the database at `path`, check it and take its lock.
    pub fn open(path: &Path) -> Result<Store, StoreError> {
        let name = path.display().to_string();
        let conn = Connection::open(path).map_err(|error| StoreError::Open {
            path: name.clone(),
            error,
        })?;
        Store::setup(conn, name, true)
    }

    /// A database in memory: the same code path, nothing survives the
    /// process. navd uses it when no database file is configured.
    pub fn in_memory() -> Result<Store, StoreError> {
        let name = ":memory:".to_owned();
        let conn = Connection::open_in_memory().map_err(|error| StoreError::Open {
            path: name.clone(),
            error,
        })?;
        Store::setup(conn, name, false)
    }

    /// The file it is kept in (`:memory:` for none).
    pub fn path(&self) -> &str {
        &self.path
    }

    fn setup(conn: Connection, path: String, file: bool) -> Result<Store, StoreError> {
        let opened = |error| open_error(&path, error);
        conn.busy_timeout(LOCK_WAIT).map_err(opened)?;
        if file {
            // Before WAL is entered, so no shared-memory index is created
            // and the lock is the file's own.
            conn.pragma_update(None, "locking_mode", "EXCLUSIVE")
                .map_err(opened)?;
            let mode: String = conn
                .pragma_update_and_check(None, "journal_mode", "WAL", |r| r.get(0))
                .map_err(opened)?;
            if !mode.eq_ignore_ascii_case("wal") {
                return Err(StoreError::NoWal { path, mode });
            }
            conn.pragma_update(None, "synchronous", "NORMAL")
                .map_err(opened)?;
            // An empty exclusive transaction takes the file's lock now, at
            // startup, rather than at the first accepted task.
            conn.execute_batch("BEGIN EXCLUSIVE; COMMIT;").map_err(opened)?;
            quick_check(&conn, &path)?;
        }
        migrate(&conn, &path)?;
        Ok(Store { conn, path })
    }

    /// Every stored task, oldest first, and the next task number.
    pub fn load(&self) -> Result<Loaded, StoreError> {
        let conn = &self.conn;
        let mut stmt = conn
            .prepare(
                "SELECT seq, id, robot, submit, state, goal_index, loop_index, error_code, \
                 error_message, accepted_at, start_at, started_at, ended_at FROM tasks ORDER BY seq",
            )
            .map_err(|e| self.sql(e))?;
        let rows = stmt
            .query_map([], RawRow::read)
            .map_err(|e| self.sql(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.sql(e))?;
        let tasks = rows
            .into_iter()
            .map(|row| row.decode(&self.path))
            .collect::<Result<Vec<_>, _>>()?;
        // The sequence outlives deleted rows; the max covers a database
        // whose sqlite_sequence was lost (e.g. a hand-made dump).
        let sequence: Option<i64> = conn
            .query_row("SELECT seq FROM sqlite_sequence WHERE name = 'tasks'", [], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| self.sql(e))?;
        let last = tasks.iter().map(|t| t.seq).max().unwrap_or(0);
        let next_seq = last.max(sequence.unwrap_or(0).max(0) as u64) + 1;
        Ok(Loaded { tasks, next_seq })
    }

    /// Store a newly accepted task.
    pub fn insert(&self, task: &StoredTask) -> Result<(), StoreError> {
        let submit = encode(&task.submit).map_err(|e| self.bad_row(&task.status.task, e.to_string()))?;
        let submit = String::from_utf8(submit).map_err(|e| self.bad_row(&task.status.task, e.to_string()))?;
        let s = &task.status;
        let (code, message) = error_columns(s.error.as_ref());
        self.conn
            .prepare_cached(
                "INSERT INTO tasks (seq, id, robot, submit, state, goal_index, loop_index, error_code, \
                 error_message, accepted_at, start_at, started_at, ended_at) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13)",
            )
            .and_then(|mut stmt| {
                stmt.execute(params![
                    task.seq as i64,
                    s.task.as_str(),
                    s.robot.as_str(),
                    submit,
                    to_text(&s.state),
                    s.progress.goal_index,
                    s.progress.loop_index,
                    code,
                    message,
                    task.status.times.accepted,
                    task.status.times.start_at,
                    task.status.times.started,
                    task.status.times.ended,
                ])
            })
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Store what changes over a task's life: state, progress, error, times.
    pub fn update(&self, task: &StoredTask) -> Result<(), StoreError> {
        let s = &task.status;
        let (code, message) = error_columns(s.error.as_ref());
        let changed = self
            .conn
            .prepare_cached(
                "UPDATE tasks SET state = ?2, goal_index = ?3, loop_index = ?4, error_code = ?5, \
                 error_message = ?6, started_at = ?7, ended_at = ?8 WHERE id = ?1",
            )
            .and_then(|mut stmt| {
                stmt.execute(params![
                    s.task.as_str(),
                    to_text(&s.state),
                    s.progress.goal_index,
                    s.progress.loop_index,
                    code,
                    message,
                    task.status.times.started,
                    task.status.times.ended,
                ])
            })
            .map_err(|e| self.sql(e))?;
        if changed == 1 {
            Ok(())
        } else {
            Err(self.bad_row(&s.task, "is not in the database".to_owned()))
        }
    }

    /// Delete tasks navd no longer remembers (the oldest finished ones).
    pub fn forget(&self, tasks: &[TaskId]) -> Result<(), StoreError> {
        let tx = self.conn.unchecked_transaction().map_err(|e| self.sql(e))?;
        for task in tasks {
            tx.execute("DELETE FROM tasks WHERE id = ?1", [task.as_str()])
                .map_err(|e| self.sql(e))?;
        }
        tx.commit().map_err(|e| self.sql(e))
    }

    fn sql(&self, error: rusqlite::Error) -> StoreError {
        StoreError::Sql {
            path: self.path.clone(),
            error,
        }
    }

    fn bad_row(&self, task: &TaskId, why: String) -> StoreError {
        StoreError::BadRow {
            path: self.path.clone(),
            task: task.to_string(),
            why,
        }
    }
}

/// The error for a failure while opening: busy means another process holds
/// the lock, corrupt is reported as such.
fn open_error(path: &str, error: rusqlite::Error) -> StoreError {
    let path = path.to_owned();
    match error.sqlite_error_code() {
        Some(rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked) => {
            StoreError::Locked { path }
        }
        Some(rusqlite::ErrorCode::DatabaseCorrupt) => StoreError::Corrupt {
            path,
            report: error.to_string(),
        },
        _ => StoreError::Open { path, error },
    }
}

/// SQLite's quick integrity check: page structure and record formats, in
/// one pass over a file of a few hundred kilobytes.
fn quick_check(conn: &Connection, path: &str) -> Result<(), StoreError> {
    let mut stmt = conn
        .prepare("PRAGMA quick_check(5)")
        .map_err(|e| open_error(path, e))?;
    let report = stmt
        .query_map([], |r| r.get::<_, String>(0))
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| open_error(path, e))?;
    if report == ["ok"] {
        Ok(())
    } else {
        Err(StoreError::Corrupt {
            path: path.to_owned(),
            report: report.join("; "),
        })
    }
}

/// Create the tables in an empty database; check the version of a used one.
fn migrate(conn: &Connection, path: &str) -> Result<(), StoreError> {
    let fail = |e| open_error(path, e);
    let count = |sql: &str| conn.query_row(sql, [], |r| r.get::<_, i64>(0)).map_err(fail);
    let tables =
        count("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%'")?;
    if tables == 0 {
        let create = format!("BEGIN; {SCHEMA} INSERT INTO schema_version VALUES ({SCHEMA_VERSION}); COMMIT;");
        return conn.execute_batch(&create).map_err(fail);
    }
    if count("SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'")? == 0 {
        return Err(StoreError::Foreign {
            path: path.to_owned(),
            why: "it has tables but no schema_version table",
        });
    }
    let found: Option<i64> = conn
        .query_row("SELECT max(version) FROM schema_version", [], |r| r.get(0))
        .map_err(fail)?;
    match found {
        Some(SCHEMA_VERSION) => Ok(()),
        Some(1) => {
            let to_2 = format!(
                "BEGIN; UPDATE tasks SET submit = json_set(submit, '$.schema', {}); \
                 UPDATE schema_version SET version = 2; COMMIT;",
                gracenav_proto::SCHEMA_VERSION
            );
            conn.execute_batch(&to_2).map_err(fail)?;
            tracing::info!(path, "task database migrated from version 1 to 2");
            Ok(())
        }
        Some(found) if found > SCHEMA_VERSION => Err(StoreError::NewerSchema {
            path: path.to_owned(),
            found,
        }),
        _ => Err(StoreError::Foreign {
            path: path.to_owned(),
            why: "its schema_version table holds no valid version",
        }),
    }
}

/// A row's columns before they are checked.
struct RawRow {
    seq: i64,
    id: String,
    robot: String,
    submit: String,
    state: String,
    goal_index: u32,
    loop_index: u32,
    error_code: Option<String>,
    error_message: Option<String>,
    times: TaskTimes,
}

impl RawRow {
    fn read(r: &Row<'_>) -> rusqlite::Result<RawRow> {
        Ok(RawRow {
            seq: r.get(0)?,
            id: r.get(1)?,
            robot: r.get(2)?,
            submit: r.get(3)?,
            state: r.get(4)?,
            goal_index: r.get(5)?,
            loop_index: r.get(6)?,
            error_code: r.get(7)?,
            error_message: r.get(8)?,
            times: TaskTimes {
                accepted: r.get(9)?,
                start_at: r.get(10)?,
                started: r.get(11)?,
                ended: r.get(12)?,
            },
        })
    }

    fn decode(self, path: &str) -> Result<StoredTask, StoreError> {
        let bad = |why: String| StoreError::BadRow {
            path: path.to_owned(),
            task: self.id.clone(),
            why,
        };
        let task = TaskId::new(self.id.clone()).map_err(|e| bad(e.to_string()))?;
        let robot = RobotId::new(self.robot.clone()).map_err(|e| bad(e.to_string()))?;
        // Checked against navd's limits when it was accepted; a limit lowered
        // since must not make an accepted task unreadable.
        let submit: TaskSubmit =
            decode_with(self.submit.as_bytes(), &unbounded()).map_err(|e| bad(format!("submit: {e}")))?;
        let state: TaskState = from_text(&self.state).map_err(|e| bad(format!("state: {e}")))?;
        let error = match (&self.error_code, &self.error_message) {
            (Some(code), Some(message)) => Some(ProtoError::new(
                from_text::<ErrorCode>(code).map_err(|e| bad(format!("error code: {e}")))?,
                message.clone(),
            )),
            _ => None,
        };
        let seq = u64::try_from(self.seq).map_err(|e| bad(format!("seq: {e}")))?;
        Ok(StoredTask {
            seq,
            submit,
            status: TaskStatus {
                task,
                robot,
                state,
                progress: Progress {
                    goal_index: self.goal_index,
                    loop_index: self.loop_index,
                    policies_to_go: None,
                    time_to_go: None,
                },
                times: self.times,
                error,
            },
        })
    }
}

fn error_columns(error: Option<&ProtoError>) -> (Option<String>, Option<&str>) {
    match error {
        Some(e) => (Some(to_text(&e.code)), Some(e.message.as_str())),
        None => (None, None),
    }
}

/// A unit enum (state, error code) as its protocol name, `running`.
fn to_text<T: Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        other => format!("{other:?}"),
    }
}

fn from_text<T: DeserializeOwned>(text: &str) -> Result<T, serde_json::Error> {
    serde_json::from_value(serde_json::Value::String(text.to_owned()))
}

fn unbounded() -> Limits {
    Limits {
        max_payload_bytes: usize::MAX,
        max_goals: usize::MAX,
        max_reference_samples: usize::MAX,
        max_tube_samples: usize::MAX,
        max_map_bytes: usize::MAX,
    }
}

mod journal;
pub use journal::{written_up_to, Journal};

#[cfg(test)]
mod tests;
