//! [`LiveView`]: `navd serve --foxglove ADDR`, the channels of a recording
//! served live over the Foxglove WebSocket protocol (subprotocol `foxglove.sdk.v1`,
//! the `foxglove` SDK's server), so Foxglove's *Open connection* shows the
//! run as it happens.
//!
//! The same channels as a recording, with the same schemas: every gracenav
//! key as it travelled (JSON, the protocol's JSON Schema) and the view
//! ([`crate::view`]: map grid, robots, funnels, obstacles, in Foxglove's own
//! protobuf schemas). A [`Tap`] queues what arrives and a thread of its own
//! draws and logs it, so a slow viewer never holds up navd. The server
//! keeps no history: the map frame is logged again whenever a viewer
//! subscribes to it.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use gracenav_proto::Keys;
use zenoh::Session;

use super::tap::{consume, Clock, Incoming, Tap, QUEUE};
use crate::library::LibraryParams;
use crate::record::{channel, message_of, MESSAGE_ENCODING};
use crate::view::{self, Frame, Message, View};

/// How often the logging thread takes what is queued, and looks whether a
/// viewer wants the map again: a viewer sees a run at most this late.
const TICK: Duration = Duration::from_millis(50);

/// The live view: a Foxglove WebSocket server fed by a tap of the
/// session. [`stop`](Self::stop) ends both.
pub struct LiveView {
    tap: Tap,
    queue: mpsc::SyncSender<Option<Incoming>>,
    logger: tokio::task::JoinHandle<()>,
    server: WebSocketServerHandle,
}

impl LiveView {
    /// Serve the keys under `keys`' prefix seen on `session`, and their
    /// view, on `addr` (port 0: any free port, see [`port`](Self::port)).
    pub async fn start(session: &Session, keys: Keys, addr: SocketAddr) -> anyhow::Result<LiveView> {
        let context = Context::new();
        let map_wanted = Arc::new(MapWanted {
            topic: view::topic(&keys, "map"),
            wanted: AtomicBool::new(false),
        });
        let server = WebSocketServer::new()
            .name(format!("gracenav navd {}", env!("CARGO_PKG_VERSION")))
            .context(&context)
            .bind(addr.ip().to_string(), addr.port())
            .listener(map_wanted.clone())
            .start()
            .await
            .with_context(|| format!("starting the Foxglove WebSocket server on {addr}"))?;
        let clock = Clock::start();
        let (queue, samples) = mpsc::sync_channel::<Option<Incoming>>(QUEUE);
        let mut channels = Channels {
            context,
            keys: keys.clone(),
            view: View::new(keys.clone(), LibraryParams::default().robot_radius),
            open: HashMap::new(),
        };
        let logger = tokio::task::spawn_blocking(move || {
            let logged = consume(&samples, TICK, |sample| {
                match sample {
                    Some(s) => channels.log(&s),
                    None if map_wanted.wanted.swap(false, Ordering::Relaxed) => {
                        if let Some(frame) = channels.view.map_frame().cloned() {
                            channels.log_frame(&frame);
                        }
                    }
                    None => {}
                }
                Ok::<(), std::convert::Infallible>(())
            });
            let Ok(()) = logged;
        });
        let tap = Tap::start(session, &keys, clock, queue.clone(), "live view").await?;
        Ok(LiveView {
            tap,
            queue,
            logger,
            server,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// Stop serving.
    pub async fn stop(self) {
        self.tap.stop().await;
        let _ = self.queue.send(None);
        if let Err(e) = self.logger.await {
            tracing::error!(error = %e, "the live view's logger panicked");
        }
        self.server.stop().wait().await;
    }
}

/// Sets `wanted` when a viewer subscribes to the map's topic. Called on the
/// server's own tasks, so it only raises a flag.
struct MapWanted {
    topic: String,
    wanted: AtomicBool,
}

impl ServerListener for MapWanted {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        if channel.topic() == self.topic {
            self.wanted.store(true, Ordering::Relaxed);
        }
    }
}

/// The server's channels, one per topic, opened on first use.
struct Channels {
    context: Arc<Context>,
    keys: Keys,
    view: View,
    open: HashMap<String, Arc<RawChannel>>,
}

impl Channels {
    /// A sample on its key's channel, if it is a key a recording keeps and
    /// its key's message, and the frames it makes.
    fn log(&mut self, s: &Incoming) {
        let Some(spec) = message_of(&self.keys, &s.key) else {
            return;
        };
        if (spec.check)(&s.payload).is_err() {
            return;
        }
        let channel = self.channel(&s.key, MESSAGE_ENCODING, || channel::schema(spec));
        if let Some(channel) = channel {
            channel.log_with_meta(&s.payload, at(s.log_time));
        }
        for frame in self.view.observe(&s.key, s.log_time, &s.payload) {
            self.log_frame(&frame);
        }
    }

    fn log_frame(&mut self, frame: &Frame) {
        let channel = self.channel(&frame.topic, Message::ENCODING, || frame.message.schema());
        // Encoded only for a viewer that subscribed.
        if let Some(channel) = channel.filter(|c| c.has_sinks()) {
            channel.log_with_meta(&frame.message.encode(), at(frame.log_time));
        }
    }

    /// `topic`'s channel, opened with `schema` on first use; `None` (said
    /// once) if the SDK refuses it.
    fn channel(
        &mut self,
        topic: &str,
        encoding: &str,
        schema: impl FnOnce() -> Schema,
    ) -> Option<&Arc<RawChannel>> {
        if !self.open.contains_key(topic) {
            let built = self
                .context
                .channel_builder(topic)
                .message_encoding(encoding)
                .schema(schema())
                .build_raw();
            match built {
                Ok(channel) => {
                    self.open.insert(topic.to_owned(), channel);
                }
                Err(e) => {
                    tracing::warn!(topic, error = %e, "the live view cannot open a channel");
                    return None;
                }
            }
        }
        self.open.get(topic)
    }
}

fn at(log_time: u64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(log_time),
    }
}
