//! What a client asks navd: one query and its one reply, and the waits
//! built on a status query, for clients in tests and benchmarks (and
//! `navd demo`, `navd latency`, the fleet bench) that start navd or a robot
//! and then talk to it; and the wait for navd's liveliness token
//! ([`watch_navd`], [`navd_shows`]), which navctl, the demo and the test
//! kit share. navctl has its own query, which waits for that token first
//! and words its errors for an operator.

use std::time::{Duration, Instant};

use anyhow::Context;
use gracenav_proto::{encode, Keys, Reply, RobotId, TaskList, TaskStatusRequest};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

/// A subscriber to navd's liveliness token under `keys` (with history, so
/// a token already there shows at once): what [`navd_shows`] waits on, and
/// what then sees the token go.
pub async fn watch_navd(
    session: &Session,
    keys: &Keys,
) -> anyhow::Result<Subscriber<FifoChannelHandler<Sample>>> {
    session
        .liveliness()
        .declare_subscriber(keys.navd_alive())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("watching navd's liveliness token")
}

/// Wait on `alive` ([`watch_navd`]) up to `within` until navd's token shows:
/// navd declares it last, once it serves. Only navd's exact key counts: a
/// peer's wildcard token (`gracenav/**`) matches the subscription too but
/// is not navd. `stopped` is asked between polls, as by [`wait_serving`].
pub async fn navd_shows(
    alive: &Subscriber<FifoChannelHandler<Sample>>,
    keys: &Keys,
    within: Duration,
    mut stopped: impl FnMut() -> Option<anyhow::Error>,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + within;
    loop {
        let poll = Duration::from_millis(200).min(deadline.saturating_duration_since(Instant::now()));
        match tokio::time::timeout(poll, alive.recv_async()).await {
            Ok(Ok(sample))
                if sample.kind() == SampleKind::Put && sample.key_expr().as_str() == keys.navd_alive() =>
            {
                return Ok(())
            }
            Ok(Ok(_)) | Err(_) => {}
            Ok(Err(e)) => anyhow::bail!("navd's liveliness token: the subscription ended: {e}"),
        }
        if let Some(e) = stopped() {
            return Err(e.context("navd stopped before serving"));
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "navd's liveliness token did not show within {within:?}"
        );
    }
}

/// One query to navd and its one reply, decoded; `None` if nothing answered
/// in time. For clients in tests and benchmarks that talk to navd.
pub async fn query<T>(
    session: &Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> anyhow::Result<Option<Reply<T>>>
where
    Reply<T>: gracenav_proto::Message,
{
    let replies = session
        .get(key)
        .payload(payload)
        .encoding(Encoding::APPLICATION_JSON)
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!(e))?;
    let Ok(reply) = replies.recv_async().await else {
        return Ok(None);
    };
    let sample = match reply.result() {
        Ok(sample) => sample,
        // Zenoh answers a query whose queryable went quiet (a navd that was
        // killed, not yet forgotten) with this error once the time is up:
        // nothing answered in time, as the contract says.
        Err(e) if e.payload().to_bytes().as_ref() == b"Timeout" => return Ok(None),
        Err(e) => anyhow::bail!("zenoh error reply: {e:?}"),
    };
    Ok(Some(
        gracenav_proto::decode(&sample.payload().to_bytes()).map_err(|e| anyhow::anyhow!("{e}"))?,
    ))
}

/// One status query for `robot`'s tasks, with a 1 s timeout: `Reply::Ok`
/// once navd knows the robot (it has had its poses), `None` if nothing
/// answered in time.
pub async fn robot_status(
    session: &Session,
    keys: &Keys,
    robot: &RobotId,
) -> anyhow::Result<Option<Reply<TaskList>>> {
    let request = TaskStatusRequest {
        task: None,
        robot: Some(robot.clone()),
    };
    let payload = encode(&request).map_err(|e| anyhow::anyhow!("{e}"))?;
    query(session, &keys.task_status(), payload, Duration::from_secs(1)).await
}

/// Wait up to `within` until navd knows `robot` ([`robot_status`]). For
/// clients that start a robot and then give it a task.
pub async fn wait_robot_known(
    session: &Session,
    keys: &Keys,
    robot: &RobotId,
    within: Duration,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + within;
    loop {
        let r = robot_status(session, keys, robot).await?;
        if let Some(Reply::Ok(_)) = r {
            return Ok(());
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "navd never saw robot {robot}'s poses within {within:?}: {r:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Wait up to `within` until navd answers a status query under `keys`: it
/// has loaded its map and serves. `stopped` is asked between tries and
/// ends the wait with its error once navd is known to have stopped (a
/// child process that exited, a task that ended). For clients that start
/// navd.
pub async fn wait_serving(
    session: &Session,
    keys: &Keys,
    within: Duration,
    mut stopped: impl FnMut() -> Option<anyhow::Error>,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + within;
    loop {
        let r: Option<Reply<TaskList>> = query(
            session,
            &keys.task_status(),
            br#"{"schema":2}"#.to_vec(),
            Duration::from_millis(300),
        )
        .await?;
        if r.is_some() {
            return Ok(());
        }
        if let Some(e) = stopped() {
            return Err(e.context("navd stopped before serving"));
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "navd did not answer a status query within {within:?}"
        );
    }
}

#[cfg(test)]
mod tests {
    use gracenav_proto::{ErrorCode, ProtoError};

    use super::*;
    use crate::config::{session_config, Mode};

    /// A session on a loopback port of its own, listening and connecting
    /// nowhere else: its queries reach only its own queryables.
    async fn alone() -> Session {
        let config = session_config(Mode::Peer, &["tcp/127.0.0.1:0".to_owned()], &[]).unwrap();
        zenoh::open(config).await.unwrap()
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_query_nothing_answers_is_none_and_a_stopped_navd_ends_the_wait() {
        let session = alone().await;
        let keys = Keys::new("link-alone").unwrap();
        let r: Option<Reply<TaskList>> = query(
            &session,
            &keys.task_status(),
            Vec::new(),
            Duration::from_millis(100),
        )
        .await
        .unwrap();
        assert!(r.is_none(), "{r:?}");
        let e = wait_serving(&session, &keys, Duration::from_secs(5), || {
            Some(anyhow::anyhow!("exit status 1"))
        })
        .await
        .unwrap_err();
        let e = format!("{e:#}");
        assert!(
            e.contains("stopped before serving") && e.contains("exit status 1"),
            "{e}"
        );
        session.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_status_reply_is_decoded_and_a_known_robot_ends_the_wait() {
        let session = alone().await;
        let keys = Keys::new("link-fake").unwrap();
        let bb1 = RobotId::new("bb1").unwrap();
        // A stand-in for navd's status queryable: it knows bb1 only.
        let queryable = session.declare_queryable(keys.task_status()).await.unwrap();
        let navd = tokio::spawn(async move {
            while let Ok(query) = queryable.recv_async().await {
                let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
                let request: TaskStatusRequest = gracenav_proto::decode(&bytes).unwrap();
                let reply: Reply<TaskList> = match request.robot {
                    Some(r) if r.as_str() != "bb1" => {
                        Reply::Error(ProtoError::new(ErrorCode::UnknownRobot, format!("no robot {r}")))
                    }
                    _ => Reply::Ok(TaskList { tasks: Vec::new() }),
                };
                let key = query.key_expr().clone();
                query.reply(key, encode(&reply).unwrap()).await.unwrap();
            }
        });
        wait_serving(&session, &keys, Duration::from_secs(5), || None)
            .await
            .unwrap();
        wait_robot_known(&session, &keys, &bb1, Duration::from_secs(5))
            .await
            .unwrap();
        let ghost = RobotId::new("ghost").unwrap();
        match robot_status(&session, &keys, &ghost).await.unwrap() {
            Some(Reply::Error(e)) => assert_eq!(e.code, ErrorCode::UnknownRobot, "{e}"),
            r => panic!("{r:?}"),
        }
        let e = wait_robot_known(&session, &keys, &ghost, Duration::from_millis(50))
            .await
            .unwrap_err();
        assert!(e.to_string().contains("ghost"), "{e}");
        navd.abort();
        session.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn only_navds_exact_token_ends_the_wait_and_the_watch_sees_it_go() {
        let session = alone().await;
        let keys = Keys::new("link-token").unwrap();
        let alive = watch_navd(&session, &keys).await.unwrap();
        // A peer's wildcard token matches the subscription but is not navd.
        let _wildcard = session.liveliness().declare_token("link-token/**").await.unwrap();
        let e = navd_shows(&alive, &keys, Duration::from_millis(300), || None)
            .await
            .unwrap_err();
        assert!(e.to_string().contains("did not show"), "{e}");
        let e = navd_shows(&alive, &keys, Duration::from_secs(5), || {
            Some(anyhow::anyhow!("exit status 1"))
        })
        .await
        .unwrap_err();
        assert!(format!("{e:#}").contains("exit status 1"), "{e:#}");
        let token = session
            .liveliness()
            .declare_token(keys.navd_alive())
            .await
            .unwrap();
        navd_shows(&alive, &keys, Duration::from_secs(5), || None)
            .await
            .unwrap();
        token.undeclare().await.unwrap();
        let gone = tokio::time::timeout(Duration::from_secs(5), alive.recv_async())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(gone.kind(), SampleKind::Delete);
        session.close().await.unwrap();
    }
}
