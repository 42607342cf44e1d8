use std::time::Instant;

use gracenav_proto::{decode, Goal, Optimality, Start};

use super::*;

pub(super) fn task(seq: u64, state: TaskState) -> StoredTask {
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
