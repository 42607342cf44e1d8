//! Recordings written here and read back with the `mcap` crate's readers.

use std::collections::HashMap;
use std::io::Cursor;

use gracenav_proto::Keys;
use mcap::{MessageStream, Summary};

use super::*;

const POSE: &[u8] = br#"{"schema":2,"time":800.0,"state":[0.5,0.5,0.0,0.0],"lean":[0.0,0.0]}"#;
const EVENT: &[u8] = br#"{"schema":2,"robot":"bb1","task":"t1","time":1767225600.0,"kind":"started"}"#;
const MAP: &[u8] = br#"{"schema":2,"ok":{"version":"9f2c41d07be3a5e8","name":"lab","format":"shapes","text":"name: lab\n"}}"#;
const SECOND: u64 = 1_000_000_000;
/// 2027-01-01, as a log time: what a recorder's clock gives.
const EPOCH: u64 = 1_798_761_600 * SECOND;

fn keys() -> Keys {
    Keys::new("site/gn").unwrap()
}

/// A finished recording in memory, written by `f`.
fn recorded(f: impl FnOnce(&mut Recording<Cursor<Vec<u8>>>)) -> (Vec<u8>, Stats) {
    let mut r = Recording::new(Cursor::new(Vec::new()), keys()).unwrap();
    f(&mut r);
    let (out, stats) = r.finish().unwrap();
    (out.into_inner(), stats)
}

#[test]
fn every_channel_is_a_key_with_its_schema_and_json_messages() {
    let (bytes, stats) = recorded(|r| {
        let w =
            |r: &mut Recording<_>, key: &str, t: u64, payload: &[u8]| r.write(key, t, None, payload).unwrap();
        assert_eq!(w(r, "site/gn/map/get", EPOCH, MAP), Written::Message);
        for i in 0..50 {
            let t = EPOCH + i * 10_000_000;
            assert_eq!(w(r, "site/gn/robot/bb1/pose", t, POSE), Written::Message);
            assert_eq!(w(r, "site/gn/robot/bb2/pose", t, POSE), Written::Message);
        }
        assert_eq!(w(r, "site/gn/robot/bb1/events", EPOCH, EVENT), Written::Message);
        assert_eq!(w(r, "site/gn/robot/bb1/alive", EPOCH, b""), Written::Foreign);
        assert_eq!(w(r, "elsewhere/robot/bb1/pose", EPOCH, POSE), Written::Foreign);
        assert!(matches!(
            w(r, "site/gn/robot/bb1/pose", EPOCH, EVENT),
            Written::Invalid(_)
        ));
    });
    assert_eq!(stats.messages, 102);
    assert_eq!((stats.foreign, stats.invalid["site/gn/robot/bb1/pose"]), (2, 1));

    let summary = Summary::read(&bytes)
        .unwrap()
        .expect("a finished file has a summary");
    let topics: HashMap<&str, &str> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().expect("every channel has a schema");
            assert_eq!(c.message_encoding, MESSAGE_ENCODING);
            assert_eq!(schema.encoding, SCHEMA_ENCODING);
            assert_eq!(c.metadata[PREFIX_METADATA], "site/gn");
            (c.topic.as_str(), schema.name.as_str())
        })
        .collect();
    assert_eq!(
        topics,
        HashMap::from([
            ("site/gn/map/get", "gracenav.map_get_reply"),
            ("site/gn/robot/bb1/pose", "gracenav.pose_update"),
            ("site/gn/robot/bb2/pose", "gracenav.pose_update"),
            ("site/gn/robot/bb1/events", "gracenav.event"),
        ])
    );
    assert_eq!(
        summary.schemas.len(),
        3,
        "one schema per message, shared by channels"
    );
    for schema in summary.schemas.values() {
        let name = schema.name.strip_prefix("gracenav.").unwrap();
        let spec = gracenav_proto::schema::find(name).unwrap();
        let data: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(data, (spec.schema)(), "{name}: the protocol's own schema");
    }
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 102);

    let messages: Vec<_> = MessageStream::new(&bytes).unwrap().map(Result::unwrap).collect();
    assert_eq!(messages.len(), 102);
    for m in &messages {
        let want: &[u8] = match m.channel.topic.rsplit('/').next().unwrap() {
            "pose" => POSE,
            "events" => EVENT,
            _ => MAP,
        };
        assert_eq!(&*m.data, want);
    }
}

#[test]
fn log_times_never_go_back_on_a_channel() {
    let times = [5, 3, 7, 7, 1, 9].map(|s| EPOCH + s * SECOND / 10);
    let (bytes, _) = recorded(|r| {
        for t in times {
            r.write("site/gn/robot/bb1/pose", t, Some(t - 1), POSE).unwrap();
            // Another channel's clock is its own.
            r.write("site/gn/robot/bb2/pose", EPOCH, None, POSE).unwrap();
        }
    });
    let mut per_channel: HashMap<String, Vec<(u64, u64)>> = HashMap::new();
    for m in MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        per_channel
            .entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, m.publish_time));
    }
    let bb1: Vec<u64> = per_channel["site/gn/robot/bb1/pose"]
        .iter()
        .map(|t| t.0)
        .collect();
    let raised = [5, 5, 7, 7, 7, 9].map(|s| EPOCH + s * SECOND / 10);
    assert_eq!(bb1, raised);
    let published: Vec<u64> = per_channel["site/gn/robot/bb1/pose"]
        .iter()
        .map(|t| t.1)
        .collect();
    assert_eq!(published, times.map(|t| t - 1), "publish times are the sender's");
    assert!(per_channel["site/gn/robot/bb2/pose"]
        .iter()
        .all(|&(log, publish)| log == EPOCH && publish == EPOCH));
}

#[test]
fn a_chunk_spans_at_most_a_second_of_log_time() {
    let (bytes, _) = recorded(|r| {
        // 3.5 s of poses at 100 Hz, and a quiet second in which only the
        // recorder's own ticks close the chunk.
        for i in 0..350 {
            r.write("site/gn/robot/bb1/pose", EPOCH + i * SECOND / 100, None, POSE)
                .unwrap();
        }
        r.tick(EPOCH + 5 * SECOND).unwrap();
        r.write("site/gn/robot/bb1/pose", EPOCH + 6 * SECOND, None, POSE)
            .unwrap();
    });
    let summary = Summary::read(&bytes).unwrap().unwrap();
    let spans: Vec<(u64, u64)> = summary
        .chunk_indexes
        .iter()
        .map(|c| (c.message_start_time - EPOCH, c.message_end_time - EPOCH))
        .collect();
    assert_eq!(spans.len(), 5, "{spans:?}");
    for (start, end) in &spans {
        assert!(end - start < SECOND, "{spans:?}");
    }
    assert_eq!(spans[4], (6 * SECOND, 6 * SECOND));
}

#[test]
fn an_unfinished_file_reads_up_to_its_last_flushed_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut r = Recording::create(&path, keys()).unwrap();
    // 2.5 s at 100 Hz: the chunks of seconds 0 and 1 are on disk, the
    // last half second is still in memory when the recorder dies.
    let mut first_chunk_end = 0;
    for i in 0..250 {
        r.write("site/gn/robot/bb1/pose", EPOCH + i * SECOND / 100, None, POSE)
            .unwrap();
        if i == 100 {
            first_chunk_end = std::fs::metadata(&path).unwrap().len() as usize;
        }
    }
    let on_disk = std::fs::read(&path).unwrap();
    // What a SIGKILL leaves: no drop, so no summary.
    std::mem::forget(r);
    let playback = Playback::from_bytes(on_disk.clone()).unwrap();
    assert!(!playback.finished());
    let whole: Vec<_> = playback.messages().map(Result::unwrap).collect();
    assert_eq!(whole.len(), 200, "two whole chunks of 100 poses");
    assert!(whole.windows(2).all(|w| w[0].log_time <= w[1].log_time));
    assert!(whole.iter().all(|m| m.channel.schema.is_some()));

    // Cut inside the second chunk (a disk that filled): the first is read
    // whole, then the reader says where it stopped.
    let cut = Playback::from_bytes(on_disk[..first_chunk_end + 20].to_vec()).unwrap();
    let messages: Vec<_> = cut.messages().collect();
    assert!(
        matches!(messages.last(), Some(Err(ReadError::Truncated))),
        "{:?}",
        messages.last()
    );
    assert_eq!(messages.iter().filter(|m| m.is_ok()).count(), 100);
}

#[test]
fn a_missing_file_and_one_that_is_not_mcap_are_named_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("none.mcap");
    let e = Playback::open(&missing).err().unwrap().to_string();
    assert!(e.contains("none.mcap"), "{e}");
    let text = dir.path().join("run.jsonl");
    std::fs::write(&text, "{}\n").unwrap();
    assert!(matches!(Playback::open(&text), Err(ReadError::NotMcap)));
    let e = Recording::create(&dir.path().join("no/such/dir/run.mcap"), keys())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("no/such/dir/run.mcap"), "{e}");
}
