//! The task database: every accepted task, its state, progress and times in
//! one SQLite file, so a navd killed at any moment (SIGKILL, OOM, a panic)
//! and restarted resumes what it had accepted, under the same ids.
//!
//! The store is synchronous and small on purpose: the hub calls it from the
//! service loop, once per accept, state change or goal reached (never per
//! pose), and each call is one prepared statement in its own transaction,
//! tens of microseconds (see the write latency test below).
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
use std::sync::{Mutex, MutexGuard};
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
    // A Mutex only to make the store Sync for the service's futures; the
    // loop is its one user, so the lock is never contended.
    conn: Mutex<Connection>,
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
        Ok(Store {
            conn: Mutex::new(conn),
            path,
        })
    }

    /// Every stored task, oldest first, and the next task number.
    pub fn load(&self) -> Result<Loaded, StoreError> {
        let conn = self.conn();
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
        self.conn()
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
            .conn()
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
        let mut conn = self.conn();
        let tx = conn.transaction().map_err(|e| self.sql(e))?;
        for task in tasks {
            tx.execute("DELETE FROM tasks WHERE id = ?1", [task.as_str()])
                .map_err(|e| self.sql(e))?;
        }
        tx.commit().map_err(|e| self.sql(e))
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding it cannot leave SQLite half-written: each
        // statement is its own transaction.
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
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

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use gracenav_proto::{decode, Goal, Optimality, Start};

    use super::*;

    fn task(seq: u64, state: TaskState) -> StoredTask {
        let submit: TaskSubmit = decode(
            br#"{"schema":2,"robot":"bb1","goal":{"kind":"patrol","goals":[{"x":1.0,"y":1.0,"vx":0.5,"vy":0.0}],"loops":"forever"},"start":{"at":1767225600.5}}"#,
        )
        .unwrap();
        StoredTask {
            seq,
            submit,
            status: TaskStatus {
                task: TaskId::new(format!("t{seq}")).unwrap(),
                robot: RobotId::new("bb1").unwrap(),
                state,
                progress: Progress::default(),
                times: TaskTimes {
                    accepted: 1767225590.25,
                    start_at: Some(1767225600.5),
                    started: None,
                    ended: None,
                },
                error: None,
            },
        }
    }

    #[test]
    fn tasks_round_trip_through_a_file_and_ids_are_not_reused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        let mut first = task(1, TaskState::Scheduled);
        let second = task(2, TaskState::Queued);
        {
            let store = Store::open(&path).unwrap();
            store.insert(&first).unwrap();
            store.insert(&second).unwrap();
            first.status.state = TaskState::Failed;
            first.status.progress.goal_index = 3;
            first.status.progress.loop_index = 7;
            first.status.error = Some(ProtoError::new(ErrorCode::Unreachable, "no chain"));
            first.status.times.started = Some(1767225600.5);
            first.status.times.ended = Some(1767225610.0);
            store.update(&first).unwrap();
            store.forget(std::slice::from_ref(&second.status.task)).unwrap();
        }
        let store = Store::open(&path).unwrap();
        let loaded = store.load().unwrap();
        assert_eq!(loaded.tasks, vec![first.clone()]);
        assert_eq!(loaded.next_seq, 3, "t2 was deleted but its number stays used");
        let submit = &loaded.tasks[0].submit;
        assert!(matches!(submit.goal, Goal::Patrol { .. }));
        assert_eq!(submit.optimality, Optimality::Fastest);
        assert_eq!(submit.start, Start::At(1767225600.5));
    }

    #[test]
    fn a_second_store_on_the_same_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        let _first = Store::open(&path).unwrap();
        let e = Store::open(&path).unwrap_err();
        assert!(matches!(e, StoreError::Locked { .. }), "{e}");
        assert!(e.to_string().contains("navd.sqlite"), "{e}");
    }

    #[test]
    fn a_version_1_database_is_migrated_and_its_tasks_load() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        {
            let store = Store::open(&path).unwrap();
            store.insert(&task(1, TaskState::Queued)).unwrap();
        }
        // What navd 1 left: version 1, its submits of protocol schema 1.
        let conn = Connection::open(&path).unwrap();
        conn.execute_batch(
            "UPDATE schema_version SET version = 1; UPDATE tasks SET submit = json_set(submit, '$.schema', 1);",
        )
        .unwrap();
        drop(conn);
        let loaded = Store::open(&path).unwrap().load().unwrap();
        assert_eq!(loaded.tasks.len(), 1);
        assert_eq!(loaded.tasks[0].submit, task(1, TaskState::Queued).submit);
        let conn = Connection::open(&path).unwrap();
        let version: i64 = conn
            .query_row("SELECT max(version) FROM schema_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(version, SCHEMA_VERSION);
    }

    #[test]
    fn a_newer_schema_is_refused_with_its_version() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        drop(Store::open(&path).unwrap());
        let conn = Connection::open(&path).unwrap();
        conn.execute("UPDATE schema_version SET version = 9", []).unwrap();
        drop(conn);
        let e = Store::open(&path).unwrap_err();
        assert!(matches!(e, StoreError::NewerSchema { found: 9, .. }), "{e}");
        assert!(e.to_string().contains("schema version 9"), "{e}");
    }

    #[test]
    fn a_foreign_database_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("other.sqlite");
        Connection::open(&path)
            .unwrap()
            .execute_batch("CREATE TABLE photos (id INTEGER);")
            .unwrap();
        let e = Store::open(&path).unwrap_err();
        assert!(matches!(e, StoreError::Foreign { .. }), "{e}");
    }

    #[test]
    fn a_file_that_is_not_a_database_is_reported_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("garbage.sqlite");
        std::fs::write(&path, vec![0x5a; 8192]).unwrap();
        let e = Store::open(&path).unwrap_err();
        assert!(matches!(e, StoreError::Open { .. }), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("garbage.sqlite") && text.contains("not a database"),
            "{text}"
        );
    }

    #[test]
    fn a_damaged_database_is_reported_as_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        {
            let store = Store::open(&path).unwrap();
            for seq in 1..=200 {
                store.insert(&task(seq, TaskState::Queued)).unwrap();
            }
        }
        // Keep the header page (so it is still a SQLite file), scribble over
        // the table pages after it.
        let mut bytes = std::fs::read(&path).unwrap();
        assert!(bytes.len() > 3 * 4096, "{} bytes", bytes.len());
        for b in &mut bytes[4096..3 * 4096] {
            *b = 0xa5;
        }
        std::fs::write(&path, bytes).unwrap();
        let e = Store::open(&path).unwrap_err();
        assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("navd.sqlite"), "{e}");
    }

    /// The writes the service loop makes: median and p99 of accepts
    /// (inserts) and state changes (updates) on a file database, printed for
    /// the record.
    #[test]
    fn accepts_and_state_changes_are_written_in_well_under_a_millisecond() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("navd.sqlite")).unwrap();
        let timed = |write: &mut dyn FnMut(u64)| {
            let mut micros: Vec<f64> = (1..=500)
                .map(|k| {
                    let start = Instant::now();
                    write(k);
                    start.elapsed().as_secs_f64() * 1e6
                })
                .collect();
            micros.sort_by(f64::total_cmp);
            (micros[micros.len() / 2], micros[micros.len() * 99 / 100])
        };
        let insert = timed(&mut |k| store.insert(&task(k, TaskState::Queued)).unwrap());
        let mut t = task(1, TaskState::Running);
        let update = timed(&mut |k| {
            t.status.progress.goal_index = k as u32;
            store.update(&t).unwrap()
        });
        for (what, (median, p99)) in [("insert", insert), ("update", update)] {
            eprintln!("store {what}: median {median:.1} µs, p99 {p99:.1} µs over 500 writes");
            // Generous: a loaded CI machine, not the figure itself.
            assert!(median < 1000.0, "{what}: median {median:.1} µs");
        }
    }
}
