//! What `navd serve` is configured with: one [`ServiceConfig`], whose
//! fields and tables are the TOML file's keys and tables, layered defaults
//! < `--config` file < command-line flags ([`ServiceConfig::layered`], with
//! figment), and the Zenoh configuration it derives: multicast scouting off
//! and explicit endpoints always, so a session opens in milliseconds and
//! never listens on every interface (ZENOH.md). The Zenoh configurations
//! themselves ([`Mode`], the participant's and the router's) are
//! `gracenav-link`'s, which the clients share without this crate.
//!
//! `navd.example.toml` at the repository root documents every key, and is
//! exactly the defaults (a test checks both). The
//! `[planner]` table (flags `--repertoire`, `--composition`) chooses what
//! navd plans with: `repertoire = "graceful" | "stop_and_go"` (the palette's
//! primitives; stop-and-go keeps hold and rest→rest moves only, in a palette
//! file of its own) and `composition = "graceful" | "prepares"` (how the
//! supervisor chains policies: the gracefully prepares graph, or the
//! prepares-only baseline). Both default to `"graceful"`; any other word is
//! an error naming the choices.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use figment::providers::{Format, Serialized, Toml};
use figment::{Figment, Provider, Source};
use gracenav_link::{check_endpoints, mode_or_file, participant_config, NAVD_ENDPOINT};
use gracenav_proto::Limits;
use serde::{Deserialize, Serialize};

use crate::primitive::Repertoire;
use crate::supervisor::Composition;

/// How navd joins the Zenoh network; defined with the clients' Zenoh
/// configuration in `gracenav-link`, so that navctl needs no server crate.
pub use gracenav_link::Mode;

/// Everything the service needs to start: the TOML file's keys, table by
/// table. A key left out of a file takes [`ServiceConfig::default`]'s
/// value; an unknown key is an error naming it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// Key prefix of every key (`gracenav`); see `proto/README.md`.
    pub prefix: String,
    /// The map to plan on (shapes or ROS map_server YAML).
    pub map: PathBuf,
    /// The palette file; `None` for the default cache path of the
    /// repertoire ([`crate::palette::cache::default_path_for`]).
    pub palette_cache: Option<PathBuf>,
    /// The task database (SQLite); `None` keeps tasks in memory only, so
    /// they do not survive a restart.
    pub database: Option<PathBuf>,
    /// An MCAP file navd records its prefix's keys into
    /// ([`super::recorder`]); `None` records nothing.
    pub record: Option<PathBuf>,
    /// Where navd serves its live view to Foxglove ([`super::live`]), as
    /// `host:port`; `None` serves none.
    pub foxglove: Option<SocketAddr>,
    /// Spacing of the reference samples in each policy switch (s).
    pub reference_period: f64,
    /// What navd plans with (`[planner]`).
    pub planner: PlannerConfig,
    /// What navd keeps and accepts at most (`[limits]`).
    pub limits: LimitsConfig,
    /// How reported obstacles are kept and swept (`[obstacles]`).
    pub obstacles: ObstacleParams,
    /// How navd joins the Zenoh network (`[zenoh]`).
    pub zenoh: ZenohConfig,
}

/// The `[planner]` table: the paper's graceful navigation by default, or
/// one of the baselines it improves on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// The primitives the palette is built from: the graceful set, or the
    /// stop-and-go baseline (hold and rest→rest moves only).
    pub repertoire: Repertoire,
    /// How each robot's supervisor composes policies: the gracefully
    /// prepares graph (the next policy sent ahead, taking over at t_f with
    /// σ, σ̇, σ̈ continuous), or the prepares-only baseline (a policy with a
    /// lower cost to go started as soon as its start domain holds the
    /// state, its reference from its own start).
    pub composition: Composition,
}

/// The `[limits]` table: what navd keeps, and what it accepts, at most.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitsConfig {
    /// Finished tasks remembered for status queries (memory and database);
    /// the oldest go first.
    pub max_finished_tasks: usize,
    /// Queued, scheduled and paused tasks at most, over all robots; a submit
    /// that would wait beyond this is refused with `busy`.
    pub max_waiting_tasks: usize,
    /// Goals in one patrol at most: each goal costs a single-goal tree.
    pub max_goals: usize,
    /// Single-goal trees kept in memory; the least recently used goes first.
    pub max_trees: usize,
    /// Bytes of single-goal trees kept in memory at most
    /// ([`MapBudget::max_tree_bytes`]).
    pub max_tree_bytes: usize,
    /// Largest request payload accepted before parsing (bytes).
    pub max_payload_bytes: usize,
    /// Robots navd keeps at most. Robots that hold no task and have sent
    /// nothing for [`FORGET_AFTER`] are forgotten first; beyond the limit a
    /// new robot's poses are dropped and counted, so a flood of made-up ids
    /// costs bounded memory and never touches a known robot.
    pub max_robots: usize,
    /// Cells of a map's grid at most ([`MapBudget::max_map_cells`]).
    pub max_map_cells: usize,
    /// Policies placed on a map at most ([`MapBudget::max_policies`]).
    pub max_policies: usize,
    /// How long a robot may go without a pose (s, navd's clock of receipt)
    /// before its running task pauses and it is told to balance in place.
    pub pose_timeout: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        let wire = Limits::default();
        let budget = MapBudget::default();
        LimitsConfig {
            max_finished_tasks: 1024,
            max_waiting_tasks: 1024,
            max_goals: wire.max_goals,
            max_trees: 64,
            max_tree_bytes: budget.max_tree_bytes,
            max_payload_bytes: wire.max_payload_bytes,
            max_robots: 4096,
            max_map_cells: budget.max_map_cells,
            max_policies: budget.max_policies,
            pose_timeout: 0.5,
        }
    }
}

impl LimitsConfig {
    /// The limits every message navd receives is decoded and checked
    /// against: the protocol's, with the two this table sets.
    pub fn wire(&self) -> Limits {
        Limits {
            max_goals: self.max_goals,
            max_payload_bytes: self.max_payload_bytes,
            ..Limits::default()
        }
    }

    /// What a map may cost.
    pub fn map_budget(&self) -> MapBudget {
        MapBudget {
            max_map_cells: self.max_map_cells,
            max_policies: self.max_policies,
            max_tree_bytes: self.max_tree_bytes,
        }
    }
}

/// How navd keeps the obstacles sources report (`[obstacles]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleParams {
    /// How long an obstacle reported without a time to live lasts (s).
    pub ttl: f64,
    /// A moving obstacle blocks the space it sweeps at its velocity over
    /// this long (s).
    pub horizon: f64,
}

impl Default for ObstacleParams {
    fn default() -> Self {
        ObstacleParams {
            ttl: 2.0,
            horizon: 2.0,
        }
    }
}

/// The `[zenoh]` table. Left out, the mode and endpoints are a Zenoh
/// file's when `config` names one, navd's own defaults otherwise.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// Peer or client; `None`: the Zenoh file's mode, else peer.
    pub mode: Option<Mode>,
    /// Endpoints to listen on (peer mode); `None`: the Zenoh file's, else
    /// [`NAVD_ENDPOINT`].
    pub listen: Option<Vec<String>>,
    /// Endpoints to connect to: other peers, or the routers in client mode;
    /// `None`: the Zenoh file's, else none.
    pub connect: Option<Vec<String>>,
    /// A Zenoh JSON5 configuration to start from (TLS, access control,
    /// router lists); the keys above go over it where given.
    pub config: Option<PathBuf>,
}

impl ZenohConfig {
    /// The mode navd joins in: the given one, the Zenoh file's, or peer.
    pub fn mode(&self) -> anyhow::Result<Mode> {
        mode_or_file(self.mode, self.config.as_deref())
    }

    /// The endpoints navd listens on; empty with a Zenoh file that gives them.
    pub fn listen(&self) -> Vec<String> {
        self.listen.clone().unwrap_or_else(|| match self.config {
            Some(_) => Vec::new(),
            None => vec![NAVD_ENDPOINT.to_owned()],
        })
    }

    /// The endpoints navd connects to.
    pub fn connect(&self) -> &[String] {
        self.connect.as_deref().unwrap_or_default()
    }

    /// The Zenoh session configuration: the Zenoh file if there is one (else
    /// zenoh's defaults), the mode, the endpoints and multicast scouting
    /// off. A client has no listen endpoints.
    pub fn session(&self) -> anyhow::Result<zenoh::Config> {
        participant_config(
            self.config.as_deref(),
            self.mode()?,
            &self.listen(),
            self.connect(),
        )
    }
}

/// What a map may cost navd (`[limits] max_map_cells`, `max_policies`,
/// `max_tree_bytes`). A
/// map whose grid has more cells is refused before anything is built. A
/// map whose finer halving rounds would pass the policy budget is placed
/// without them ([`crate::library::Library::instantiate_within`]); one whose
/// d grid and narrow scales alone pass it is refused as soon as placement
/// does, so a small file describing a huge site cannot exhaust memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MapBudget {
    /// Cells of the map's grid at most: the image's pixels for a ROS map,
    /// the bounds' area over the field resolution squared for a shapes map.
    /// 25 M: 100 m × 100 m at 2 cm, 250 m × 250 m at 5 cm.
    pub max_map_cells: usize,
    /// Policies placed at most. 16 M: about 0.6 GB with the graph (about
    /// 33–39 B per policy kept, plus about 3.4 B per policy for each cached
    /// tree): depot's 4.68 M peak at 192 MB in `navd bench`, the synthetic
    /// 100 m × 100 m site's 12.0 M (its finer halving rounds left out) at
    /// 565 MB.
    pub max_policies: usize,
    /// Bytes of single-goal trees the planner's cache keeps at most, beside
    /// `max_trees`: the least recently used go first, and the newest stays
    /// whatever its size. 512 MiB: 32 of depot's 16 MB trees, a dozen on a
    /// map at `max_policies`. A tree a task runs on stays with the task.
    pub max_tree_bytes: usize,
}

impl Default for MapBudget {
    fn default() -> Self {
        MapBudget {
            max_map_cells: 25_000_000,
            max_policies: 16_000_000,
            max_tree_bytes: 512 << 20,
        }
    }
}

/// How long a robot that holds no task and sends nothing (no pose, no
/// liveliness token) is remembered (s of navd's clock).
pub const FORGET_AFTER: f64 = 60.0;

/// The shortest pose timeout accepted (s): poses come every 10 ms, and a
/// shorter timeout would pause tasks on ordinary scheduling jitter.
pub const MIN_POSE_TIMEOUT: f64 = 0.05;

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            prefix: gracenav_proto::keys::DEFAULT_PREFIX.to_owned(),
            map: PathBuf::from("maps/lab.yaml"),
            palette_cache: None,
            database: None,
            record: None,
            foxglove: None,
            reference_period: 0.05,
            planner: PlannerConfig::default(),
            limits: LimitsConfig::default(),
            obstacles: ObstacleParams::default(),
            zenoh: ZenohConfig::default(),
        }
    }
}

/// Figment's errors as an operator reads them: the file, the key (as the
/// file spells it, without figment's profile) and what is wrong with it.
fn described(errors: figment::Error) -> anyhow::Error {
    let lines: Vec<String> = errors
        .into_iter()
        .map(|e| {
            let place = match e.metadata.as_ref().and_then(|m| m.source.as_ref()) {
                Some(Source::File(path)) => format!("config file {}", path.display()),
                _ => e
                    .metadata
                    .as_ref()
                    .map_or("configuration".to_owned(), |m| m.name.to_string()),
            };
            match e.path.join(".") {
                key if key.is_empty() => format!("{place}: {}", e.kind),
                key => format!("{place}: `{key}`: {}", e.kind),
            }
        })
        .collect();
    anyhow::anyhow!(lines.join("\n"))
}

/// The keys holding paths: relative in a file, they are relative to the
/// file's directory, so a service's file means the same from any working
/// directory; given as flags, to the working directory.
const PATH_KEYS: [&str; 5] = ["map", "palette_cache", "database", "record", "zenoh.config"];

impl ServiceConfig {
    /// The configuration of `navd serve`: the defaults, then the TOML file
    /// `file` if given, then `flags` (any figment provider, e.g.
    /// [`Serialized::default`] per given flag), each key of a later layer
    /// over an earlier's; checked.
    pub fn layered(file: Option<&Path>, flags: impl Provider) -> anyhow::Result<ServiceConfig> {
        let mut figment = Figment::from(Serialized::defaults(ServiceConfig::default()));
        if let Some(path) = file {
            anyhow::ensure!(path.is_file(), "config file {}: not found", path.display());
            figment = figment.merge(Toml::file_exact(path));
        }
        ServiceConfig::extract(figment.merge(flags))
    }

    /// The configuration `figment` gives, its file paths relative to the
    /// files that named them, checked.
    fn extract(figment: Figment) -> anyhow::Result<ServiceConfig> {
        let mut config: ServiceConfig = figment.extract().map_err(described)?;
        for key in PATH_KEYS {
            let dir = figment.find_metadata(key).and_then(|m| match &m.source {
                Some(Source::File(file)) => file.parent().map(Path::to_path_buf),
                _ => None,
            });
            if let (Some(dir), Some(path)) = (dir, config.path_mut(key)) {
                if path.is_relative() {
                    *path = dir.join(&*path);
                }
            }
        }
        config.validate()?;
        Ok(config)
    }

    /// The path at one of [`PATH_KEYS`], if it is set.
    fn path_mut(&mut self, key: &str) -> Option<&mut PathBuf> {
        match key {
            "map" => Some(&mut self.map),
            "palette_cache" => self.palette_cache.as_mut(),
            "database" => self.database.as_mut(),
            "record" => self.record.as_mut(),
            "zenoh.config" => self.zenoh.config.as_mut(),
            _ => None,
        }
    }

    /// The Zenoh session configuration ([`ZenohConfig::session`]).
    pub fn zenoh_config(&self) -> anyhow::Result<zenoh::Config> {
        self.zenoh.session()
    }

    /// Check what the types cannot: a usable prefix, period, limits,
    /// endpoints and Zenoh configuration.
    pub fn validate(&self) -> anyhow::Result<()> {
        gracenav_proto::Keys::new(&self.prefix).with_context(|| format!("key prefix {:?}", self.prefix))?;
        anyhow::ensure!(
            self.reference_period.is_finite() && self.reference_period > 0.0,
            "the reference sample period must be positive, got {}",
            self.reference_period
        );
        anyhow::ensure!(
            self.obstacles.ttl.is_finite()
                && self.obstacles.ttl > 0.0
                && self.obstacles.ttl <= gracenav_proto::MAX_OBSTACLE_TTL
                && self.obstacles.horizon.is_finite()
                && (0.0..=60.0).contains(&self.obstacles.horizon),
            "[obstacles]: ttl must be in (0, {}] s and horizon in [0, 60] s, got ttl {} and horizon {}",
            gracenav_proto::MAX_OBSTACLE_TTL,
            self.obstacles.ttl,
            self.obstacles.horizon
        );
        let l = &self.limits;
        anyhow::ensure!(
            l.pose_timeout.is_finite() && l.pose_timeout >= MIN_POSE_TIMEOUT,
            "pose_timeout: must be at least {MIN_POSE_TIMEOUT} s, got {}",
            l.pose_timeout
        );
        anyhow::ensure!(l.max_trees >= 1, "max_trees: keep at least one tree");
        anyhow::ensure!(l.max_robots >= 1, "max_robots: allow at least one robot");
        anyhow::ensure!(
            l.max_map_cells >= 1 && l.max_policies >= 1,
            "max_map_cells, max_policies: allow at least one"
        );
        anyhow::ensure!(l.max_goals >= 1, "max_goals: allow at least one goal");
        anyhow::ensure!(
            l.max_payload_bytes >= 1024,
            "max_payload_bytes: {} bytes is too small for any request",
            l.max_payload_bytes
        );
        let z = &self.zenoh;
        let listen = z.listen();
        for (key, endpoints) in [("listen", listen.as_slice()), ("connect", z.connect())] {
            check_endpoints(key, endpoints)?;
        }
        // With a Zenoh file, empty lists mean "the file's endpoints".
        if z.config.is_none() {
            match z.mode()? {
                Mode::Peer => anyhow::ensure!(
                    !listen.is_empty(),
                    "a peer needs a listen endpoint (else zenoh listens on every interface)"
                ),
                Mode::Client => {
                    anyhow::ensure!(!z.connect().is_empty(), "a client needs a router to connect to")
                }
            }
        }
        // What only zenoh checks (its file, its other keys), before startup.
        self.zenoh_config().map(drop)
    }
}

#[cfg(test)]
mod tests;
