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
//! subscribes to it. Each robot's tree toward its goal (`{p}/view/tree`,
//! navd's own, see [`View::tree`]) is drawn only while a viewer subscribes
//! to it: when it subscribes, and whenever a robot's tree changes.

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

use super::tap::{consume, navd_view, Clock, Incoming, Tap, TreeOf, QUEUE};
use crate::record::{channel, message_of, MESSAGE_ENCODING};
use crate::view::{self, Frame, Message, View};
use foxglove::messages::SceneUpdate;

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
    pub async fn start(
        session: &Session,
        keys: Keys,
        addr: SocketAddr,
        trees: Option<TreeOf>,
    ) -> anyhow::Result<LiveView> {
        let context = Context::new();
        let wanted = Arc::new(Wanted {
            map: Want::new(view::topic(&keys, "map")),
            tree: Want::new(view::topic(&keys, "tree")),
        });
        let server = WebSocketServer::new()
            .name(format!("gracenav navd {}", env!("CARGO_PKG_VERSION")))
            .context(&context)
            .bind(addr.ip().to_string(), addr.port())
            .listener(wanted.clone())
            .start()
            .await
            .with_context(|| format!("starting the Foxglove WebSocket server on {addr}"))?;
        let clock = Clock::start();
        let (queue, samples) = mpsc::sync_channel::<Option<Incoming>>(QUEUE);
        let mut channels = Channels {
            context,
            keys: keys.clone(),
            view: navd_view(keys.clone()),
            open: HashMap::new(),
            tree_topic: wanted.tree.topic.clone(),
        };
        if trees.is_some() {
            // Advertised from the start: a viewer subscribes to what it sees.
            let empty = Message::Scene(SceneUpdate::default());
            let topic = channels.tree_topic.clone();
            channels.channel(&topic, Message::ENCODING, || empty.schema());
        }
        let logger = tokio::task::spawn_blocking(move || {
            let logged = consume(&samples, TICK, |sample| {
                match sample {
                    Some(s) => channels.log(&s, trees.as_ref()),
                    None => {
                        if wanted.map.taken() {
                            if let Some(frame) = channels.view.map_frame().cloned() {
                                channels.log_frame(&frame);
                            }
                        }
                        if let Some(trees) = trees.as_ref().filter(|_| wanted.tree.taken()) {
                            channels.all_trees(trees, clock.now());
                        }
                    }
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

/// Raises a topic's flag when a viewer subscribes to it: the map's, to
/// send it again, and the tree's, to draw every robot's. Called on the
/// server's own tasks, so it only raises flags.
struct Wanted {
    map: Want,
    tree: Want,
}

struct Want {
    topic: String,
    wanted: AtomicBool,
}

impl Want {
    fn new(topic: String) -> Want {
        Want {
            topic,
            wanted: AtomicBool::new(false),
        }
    }

    /// Whether a viewer subscribed since this was last asked.
    fn taken(&self) -> bool {
        self.wanted.swap(false, Ordering::Relaxed)
    }
}

impl ServerListener for Wanted {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        for want in [&self.map, &self.tree] {
            if channel.topic() == want.topic {
                want.wanted.store(true, Ordering::Relaxed);
            }
        }
    }
}

/// The server's channels, one per topic, opened on first use.
struct Channels {
    context: Arc<Context>,
    keys: Keys,
    view: View,
    open: HashMap<String, Arc<RawChannel>>,
    /// `{p}/view/tree`, made once: it is looked up on every sample.
    tree_topic: String,
}

impl Channels {
    /// A sample on its key's channel, if it is a key a recording keeps and
    /// its key's message, and the frames it makes.
    fn log(&mut self, s: &Incoming, trees: Option<&TreeOf>) {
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
        // Drawn only for a viewer: a tree costs milliseconds to draw.
        let tree = trees
            .filter(|_| self.has_sinks(&self.tree_topic))
            .and_then(|t| self.view.tree_after(&s.key, s.log_time, &**t));
        if let Some(frame) = tree {
            self.log_frame(&frame);
        }
    }

    /// Every drawn robot's tree, again: a viewer just subscribed.
    fn all_trees(&mut self, trees: &TreeOf, log_time: u64) {
        let robots: Vec<_> = self.view.robots().cloned().collect();
        for robot in robots {
            let now = trees(&robot);
            if let Some(frame) = self
                .view
                .tree(&robot, log_time, now.as_ref().map(|(l, t)| (&**l, t)), true)
            {
                self.log_frame(&frame);
            }
        }
    }

    fn has_sinks(&self, topic: &str) -> bool {
        self.open.get(topic).is_some_and(|c| c.has_sinks())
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
