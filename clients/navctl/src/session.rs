//! The Zenoh session navctl opens, and the query/reply plumbing: wait for
//! navd's liveliness token, send one request, decode the one reply.

use std::fmt;
use std::time::{Duration, Instant};

use anyhow::Context;
use gracenav_link::{navd_shows, watch_navd};
use gracenav_proto::{decode, encode, Keys, Message, Reply};
use zenoh::bytes::Encoding;
use zenoh::Session;

use crate::args::{Cli, Mode};

/// navd could not be reached: nothing answered in time, or the session could
/// not even open. Its text says what to check.
#[derive(Debug)]
pub struct Unreachable(pub String);

impl fmt::Display for Unreachable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Unreachable {}

/// An open session and what navctl needs to talk to navd on it.
pub struct Client {
    session: Session,
    /// The keys under `--prefix`.
    pub keys: Keys,
    timeout: Duration,
    endpoint: String,
}

/// The Zenoh configuration for `cli`: a participant's
/// ([`ZenohArgs::participant_config`](gracenav_link::ZenohArgs)), which
/// listens nowhere unless `--listen` is given.
pub fn zenoh_config(cli: &Cli) -> anyhow::Result<zenoh::Config> {
    let z = &cli.zenoh;
    z.participant_config().with_context(|| match &z.zenoh_config {
        Some(file) => format!("--connect {:?} with --zenoh-config {}", z.connect, file.display()),
        None => format!(
            "--connect {:?}: a zenoh endpoint is e.g. tcp/127.0.0.1:7447",
            z.connect
        ),
    })
}

impl Client {
    /// Open the session. In client mode zenoh fails at once when nothing
    /// listens at `--connect`; that is reported as [`Unreachable`].
    pub async fn open(cli: &Cli) -> anyhow::Result<Client> {
        let keys = Keys::new(&cli.prefix).with_context(|| format!("--prefix {:?}", cli.prefix))?;
        let config = zenoh_config(cli)?;
        let endpoint = match cli.zenoh.participant_connect() {
            connect if connect.is_empty() => "the --zenoh-config file's endpoints".to_owned(),
            connect => connect.join(", "),
        };
        let mode = cli.zenoh.mode()?;
        let session = zenoh::open(config).await.map_err(|e| {
            let hint = match mode {
                Mode::Client => format!(
                    "in client mode navctl needs a zenoh router (zenohd) or a navd listening at {ep}: \
                     start one there, point --connect at the right endpoint, or use --mode peer",
                    ep = endpoint
                ),
                Mode::Peer => format!("check --connect {endpoint}"),
            };
            anyhow::Error::new(Unreachable(format!(
                "cannot open a zenoh session to {endpoint}: {e}; {hint}"
            )))
        })?;
        Ok(Client {
            session,
            keys,
            timeout: cli.timeout,
            endpoint,
        })
    }

    /// The session, for subscriptions.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// Send `request` on `key` and decode navd's one reply, all within
    /// `--timeout`.
    pub async fn query<Req: Message, T>(&self, key: &str, request: &Req) -> anyhow::Result<Reply<T>>
    where
        Reply<T>: Message,
    {
        self.query_within(key, request, self.timeout).await
    }

    /// Send `request` on `key` and decode navd's one reply. Waits first for
    /// navd's liveliness token (within `--timeout`), so a query is not lost
    /// to a session whose routes are not yet known; then for the reply,
    /// within `reply_timeout` of the start.
    pub async fn query_within<Req: Message, T>(
        &self,
        key: &str,
        request: &Req,
        reply_timeout: Duration,
    ) -> anyhow::Result<Reply<T>>
    where
        Reply<T>: Message,
    {
        let start = Instant::now();
        self.wait_navd(key, start + self.timeout).await?;
        let payload = encode(request).context("encoding the request")?;
        let remaining = (start + reply_timeout)
            .saturating_duration_since(Instant::now())
            .max(Duration::from_millis(1));
        let replies = self
            .session
            .get(key)
            .payload(payload)
            .encoding(Encoding::APPLICATION_JSON)
            .timeout(remaining)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("querying {key}"))?;
        let Ok(reply) = replies.recv_async().await else {
            return Err(self.no_reply(key, reply_timeout).into());
        };
        match reply.result() {
            Ok(sample) => {
                let bytes = sample.payload().to_bytes();
                decode(&bytes).with_context(|| {
                    format!("navd's reply on {key} does not decode: navctl and navd may be different releases; use matching ones")
                })
            }
            Err(e) => {
                let text = e
                    .payload()
                    .try_to_string()
                    .map(|s| s.into_owned())
                    .unwrap_or_default();
                anyhow::bail!("zenoh error reply on {key}: {text}; see navd's log")
            }
        }
    }

    /// Wait, within `--timeout`, until navd's liveliness token is seen: the
    /// session then reaches navd, and subscriptions declared before are
    /// known to it. `key` names what navctl is after, for the error.
    pub async fn await_navd(&self, key: &str) -> anyhow::Result<()> {
        self.wait_navd(key, Instant::now() + self.timeout).await
    }

    /// Wait until navd's liveliness token is seen, or fail at `deadline`.
    async fn wait_navd(&self, key: &str, deadline: Instant) -> anyhow::Result<()> {
        let alive = watch_navd(&self.session, &self.keys).await?;
        let within = deadline.saturating_duration_since(Instant::now());
        navd_shows(&alive, &self.keys, within, || None)
            .await
            .map_err(|_| self.no_navd(key).into())
    }

    /// No navd token seen under the prefix within `--timeout`.
    fn no_navd(&self, key: &str) -> Unreachable {
        Unreachable(format!(
            "no navd answered on {key} within {}s: is navd running (`navd serve`), under --prefix {} \
             and reachable at {}? Start it, or pass the --prefix and --connect it uses",
            self.timeout.as_secs_f64(),
            self.keys.prefix(),
            self.endpoint
        ))
    }

    /// navd is there but sent no reply within `waited`.
    fn no_reply(&self, key: &str, waited: Duration) -> Unreachable {
        Unreachable(format!(
            "navd is up but did not answer on {key} within {}s: it may be overloaded; see navd's log, \
             or retry with a longer --timeout",
            waited.as_secs_f64()
        ))
    }

    /// Close the session cleanly.
    pub async fn close(self) {
        let _ = self.session.close().await;
    }
}
