//! What `navd serve` is configured with: the [`ServiceConfig`], the TOML
//! file it can be read from ([`Settings`], layered defaults < file < command
//! line), and the Zenoh configuration it derives: multicast scouting off and
//! explicit endpoints always, so a session opens in milliseconds and never
//! listens on every interface (ZENOH.md). The Zenoh configurations
//! themselves ([`Mode`], the participant's and the router's) are
//! `gracenav-link`'s, which the clients share without this crate.
//!
//! `navd.example.toml` at the repository root documents every key. The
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
use gracenav_link::{check_endpoints, file_mode, participant_config, NAVD_ENDPOINT};
use gracenav_proto::Limits;
use serde::Deserialize;

use crate::primitive::Repertoire;
use crate::supervisor::Composition;

/// How navd joins the Zenoh network; defined with the clients' Zenoh
/// configuration in `gracenav-link`, so that navctl needs no server crate.
pub use gracenav_link::Mode;

/// Everything the service needs to start.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Key prefix of every key (`gracenav`); see `proto/README.md`.
    pub prefix: String,
    /// The map to plan on (shapes or ROS map_server YAML).
    pub map: PathBuf,
    /// The palette file; `None` for the default cache path of the
    /// repertoire ([`crate::palette::cache::default_path_for`]).
    pub palette_cache: Option<PathBuf>,
    /// The primitives the palette is built from: the graceful set, or the
    /// stop-and-go baseline (hold and rest→rest moves only).
    pub repertoire: Repertoire,
    /// How each robot's supervisor composes policies: the gracefully
    /// prepares graph (the next policy sent ahead, taking over at t_f with
    /// σ, σ̇, σ̈ continuous), or the prepares-only baseline (a policy with a
    /// lower cost to go started as soon as its start domain holds the
    /// state, its reference from its own start).
    pub composition: Composition,
    /// The task database (SQLite); `None` keeps tasks in memory only, so
    /// they do not survive a restart.
    pub database: Option<PathBuf>,
    /// An MCAP file navd records its prefix's keys into
    /// ([`super::recorder`]); `None` records nothing.
    pub record: Option<PathBuf>,
    /// Where navd serves its live view to Foxglove ([`super::live`]), as
    /// `host:port`; `None` serves none.
    pub foxglove: Option<SocketAddr>,
    /// A Zenoh JSON5 configuration to start from (TLS, access control,
    /// router lists). `mode` is set over it; `listen` and `connect` only
    /// when not empty, so the file's own endpoints are used otherwise.
    pub zenoh_file: Option<PathBuf>,
    /// Endpoints to listen on (peer mode only).
    pub listen: Vec<String>,
    /// Endpoints to connect to: other peers, or the routers in client mode.
    pub connect: Vec<String>,
    /// Peer or client.
    pub mode: Mode,
    /// Spacing of the reference samples in each policy switch (s).
    pub reference_period: f64,
    /// Size limits on what navd receives.
    pub limits: Limits,
    /// Single-goal trees kept in memory; the least recently used goes first.
    pub max_trees: usize,
    /// Finished tasks remembered for status queries; the oldest go first.
    pub max_finished_tasks: usize,
    /// Queued, scheduled and paused tasks at most, over all robots; a submit
    /// that would wait beyond this is refused with `busy`.
    pub max_waiting_tasks: usize,
    /// Robots navd keeps at most. Robots that hold no task and have sent
    /// nothing for [`FORGET_AFTER`] are forgotten first; beyond the limit a
    /// new robot's poses are dropped and counted, so a flood of made-up ids
    /// costs bounded memory and never touches a known robot.
    pub max_robots: usize,
    /// What a map (the startup map or a map put) may cost: over it, the map
    /// is refused with `too_large` and the running map stays.
    pub map_budget: MapBudget,
    /// How long a robot may go without a pose (s, navd's clock of receipt)
    /// before its running task pauses and it is told to balance in place.
    pub pose_timeout: f64,
    /// How reported obstacles are kept and swept (`[obstacles]`).
    pub obstacles: ObstacleParams,
}

/// How navd keeps the obstacles sources report (`[obstacles]`).
#[derive(Debug, Clone, Copy, PartialEq)]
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

/// What a map may cost navd (`[limits] max_map_cells`, `max_policies`). A
/// map whose grid has more cells is refused before anything is built; one
/// that needs more policies is refused as soon as placement passes the
/// budget, so a small file describing a huge site cannot exhaust memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MapBudget {
    /// Cells of the map's grid at most: the image's pixels for a ROS map,
    /// the bounds' area over the field resolution squared for a shapes map.
    /// 25 M: 100 m × 100 m at 2 cm, 250 m × 250 m at 5 cm.
    pub max_map_cells: usize,
    /// Policies placed at most. 8 M: under 1 GB with the graph and a tree
    /// (about 75 B per policy kept, 105 B at the peak of building them:
    /// depot's 4.68 M peak at 490 MB in `navd bench`).
    pub max_policies: usize,
}

impl Default for MapBudget {
    fn default() -> Self {
        MapBudget {
            max_map_cells: 25_000_000,
            max_policies: 8_000_000,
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
            repertoire: Repertoire::Graceful,
            composition: Composition::Graceful,
            database: None,
            record: None,
            foxglove: None,
            zenoh_file: None,
            listen: vec![NAVD_ENDPOINT.to_owned()],
            connect: Vec::new(),
            mode: Mode::Peer,
            reference_period: 0.05,
            limits: Limits::default(),
            max_trees: 64,
            max_finished_tasks: 1024,
            max_waiting_tasks: 1024,
            max_robots: 4096,
            map_budget: MapBudget::default(),
            pose_timeout: 0.5,
            obstacles: ObstacleParams::default(),
        }
    }
}

impl ServiceConfig {
    /// The Zenoh session configuration: the Zenoh file if there is one (else
    /// zenoh's defaults), the mode, the endpoints and multicast scouting off.
    /// A client has no listen endpoints.
    pub fn zenoh_config(&self) -> anyhow::Result<zenoh::Config> {
        participant_config(self.zenoh_file.as_deref(), self.mode, &self.listen, &self.connect)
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
        anyhow::ensure!(
            self.pose_timeout.is_finite() && self.pose_timeout >= MIN_POSE_TIMEOUT,
            "pose_timeout: must be at least {MIN_POSE_TIMEOUT} s, got {}",
            self.pose_timeout
        );
        anyhow::ensure!(self.max_trees >= 1, "max_trees: keep at least one tree");
        anyhow::ensure!(self.max_robots >= 1, "max_robots: allow at least one robot");
        anyhow::ensure!(
            self.map_budget.max_map_cells >= 1 && self.map_budget.max_policies >= 1,
            "max_map_cells, max_policies: allow at least one"
        );
        anyhow::ensure!(self.limits.max_goals >= 1, "max_goals: allow at least one goal");
        anyhow::ensure!(
            self.limits.max_payload_bytes >= 1024,
            "max_payload_bytes: {} bytes is too small for any request",
            self.limits.max_payload_bytes
        );
        for (key, endpoints) in [("listen", &self.listen), ("connect", &self.connect)] {
            check_endpoints(key, endpoints)?;
        }
        // With a Zenoh file, empty lists mean "the file's endpoints".
        if self.zenoh_file.is_none() {
            match self.mode {
                Mode::Peer => anyhow::ensure!(
                    !self.listen.is_empty(),
                    "a peer needs a listen endpoint (else zenoh listens on every interface)"
                ),
                Mode::Client => {
                    anyhow::ensure!(!self.connect.is_empty(), "a client needs a router to connect to")
                }
            }
        }
        // What only zenoh checks (its file, its other keys), before startup.
        self.zenoh_config().map(drop)
    }
}

/// `navd serve`'s settings as a TOML file or the command line gives them:
/// every key optional, unknown keys an error. [`Settings::over`] layers the
/// command line over the file; [`Settings::resolve`] fills in the defaults.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Key prefix of every key.
    pub prefix: Option<String>,
    /// The map to plan on.
    pub map: Option<PathBuf>,
    /// The palette file.
    pub palette_cache: Option<PathBuf>,
    /// The task database.
    pub database: Option<PathBuf>,
    /// The MCAP recording.
    pub record: Option<PathBuf>,
    /// The Foxglove live view's address.
    pub foxglove: Option<SocketAddr>,
    /// Spacing of the reference samples in each switch (s).
    pub reference_period: Option<f64>,
    /// `[planner]`.
    #[serde(default)]
    pub planner: PlannerSettings,
    /// `[limits]`.
    #[serde(default)]
    pub limits: LimitSettings,
    /// `[zenoh]`.
    #[serde(default)]
    pub zenoh: ZenohSettings,
    /// `[obstacles]`.
    #[serde(default)]
    pub obstacles: ObstacleSettings,
}

/// The `[obstacles]` table.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSettings {
    /// How long an obstacle without a time to live lasts (s).
    pub ttl: Option<f64>,
    /// How far ahead a moving obstacle's sweep reaches (s).
    pub horizon: Option<f64>,
}

/// The `[planner]` table: what navd plans with, the paper's graceful
/// navigation by default, or one of the baselines it improves on.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerSettings {
    /// `"graceful"` or `"stop_and_go"`.
    pub repertoire: Option<Repertoire>,
    /// `"graceful"` or `"prepares"`.
    pub composition: Option<Composition>,
}

/// The `[limits]` table.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitSettings {
    /// Finished tasks remembered (memory and database).
    pub max_finished_tasks: Option<usize>,
    /// Queued, scheduled and paused tasks at most.
    pub max_waiting_tasks: Option<usize>,
    /// Goals per patrol at most.
    pub max_goals: Option<usize>,
    /// Single-goal trees cached.
    pub max_trees: Option<usize>,
    /// Largest request payload (bytes).
    pub max_payload_bytes: Option<usize>,
    /// Seconds without a pose before a running task pauses.
    pub pose_timeout: Option<f64>,
    /// Robots kept at most.
    pub max_robots: Option<usize>,
    /// Cells of a map's grid at most.
    pub max_map_cells: Option<usize>,
    /// Policies placed on a map at most.
    pub max_policies: Option<usize>,
}

/// The `[zenoh]` table.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// Peer or client.
    pub mode: Option<Mode>,
    /// Endpoints to listen on.
    pub listen: Option<Vec<String>>,
    /// Endpoints to connect to.
    pub connect: Option<Vec<String>>,
    /// A Zenoh JSON5 configuration file to start from.
    pub config: Option<PathBuf>,
}

impl Settings {
    /// The settings of a TOML file. Relative paths in it are relative to
    /// the file's directory, so a service's file means the same from any
    /// working directory.
    pub fn from_file(path: &Path) -> anyhow::Result<Settings> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading config file {}", path.display()))?;
        let settings: Settings =
            toml::from_str(&text).with_context(|| format!("config file {}", path.display()))?;
        let dir = path.parent().unwrap_or(Path::new(""));
        Ok(settings.relative_to(dir))
    }

    fn relative_to(mut self, dir: &Path) -> Settings {
        for path in [
            &mut self.map,
            &mut self.palette_cache,
            &mut self.database,
            &mut self.record,
            &mut self.zenoh.config,
        ]
        .into_iter()
        .flatten()
        {
            if path.is_relative() {
                *path = dir.join(&*path);
            }
        }
        self
    }

    /// These settings where given, `base`'s elsewhere.
    pub fn over(self, base: Settings) -> Settings {
        let (l, b) = (self.limits, base.limits);
        let (z, bz) = (self.zenoh, base.zenoh);
        let (p, bp) = (self.planner, base.planner);
        Settings {
            prefix: self.prefix.or(base.prefix),
            map: self.map.or(base.map),
            palette_cache: self.palette_cache.or(base.palette_cache),
            database: self.database.or(base.database),
            record: self.record.or(base.record),
            foxglove: self.foxglove.or(base.foxglove),
            reference_period: self.reference_period.or(base.reference_period),
            planner: PlannerSettings {
                repertoire: p.repertoire.or(bp.repertoire),
                composition: p.composition.or(bp.composition),
            },
            limits: LimitSettings {
                max_finished_tasks: l.max_finished_tasks.or(b.max_finished_tasks),
                max_waiting_tasks: l.max_waiting_tasks.or(b.max_waiting_tasks),
                max_goals: l.max_goals.or(b.max_goals),
                max_trees: l.max_trees.or(b.max_trees),
                max_payload_bytes: l.max_payload_bytes.or(b.max_payload_bytes),
                pose_timeout: l.pose_timeout.or(b.pose_timeout),
                max_robots: l.max_robots.or(b.max_robots),
                max_map_cells: l.max_map_cells.or(b.max_map_cells),
                max_policies: l.max_policies.or(b.max_policies),
            },
            zenoh: ZenohSettings {
                mode: z.mode.or(bz.mode),
                listen: z.listen.or(bz.listen),
                connect: z.connect.or(bz.connect),
                config: z.config.or(bz.config),
            },
            obstacles: ObstacleSettings {
                ttl: self.obstacles.ttl.or(base.obstacles.ttl),
                horizon: self.obstacles.horizon.or(base.obstacles.horizon),
            },
        }
    }

    /// The service configuration: these settings, [`ServiceConfig::default`]
    /// where absent, checked. With a Zenoh file, absent endpoints and mode
    /// are the file's rather than navd's defaults.
    pub fn resolve(self) -> anyhow::Result<ServiceConfig> {
        let d = ServiceConfig::default();
        let z = self.zenoh;
        let file_mode = match &z.config {
            Some(path) if z.mode.is_none() => file_mode(path)?,
            _ => None,
        };
        let default_endpoints = |endpoints: Vec<String>| match z.config {
            Some(_) => Vec::new(),
            None => endpoints,
        };
        let l = self.limits;
        let config = ServiceConfig {
            prefix: self.prefix.unwrap_or(d.prefix),
            map: self.map.unwrap_or(d.map),
            palette_cache: self.palette_cache.or(d.palette_cache),
            repertoire: self.planner.repertoire.unwrap_or(d.repertoire),
            composition: self.planner.composition.unwrap_or(d.composition),
            database: self.database.or(d.database),
            record: self.record.or(d.record),
            foxglove: self.foxglove.or(d.foxglove),
            listen: z.listen.unwrap_or_else(|| default_endpoints(d.listen)),
            connect: z.connect.unwrap_or_else(|| default_endpoints(d.connect)),
            mode: z.mode.or(file_mode).unwrap_or(d.mode),
            zenoh_file: z.config,
            reference_period: self.reference_period.unwrap_or(d.reference_period),
            limits: Limits {
                max_goals: l.max_goals.unwrap_or(d.limits.max_goals),
                max_payload_bytes: l.max_payload_bytes.unwrap_or(d.limits.max_payload_bytes),
                ..d.limits
            },
            max_trees: l.max_trees.unwrap_or(d.max_trees),
            max_finished_tasks: l.max_finished_tasks.unwrap_or(d.max_finished_tasks),
            max_waiting_tasks: l.max_waiting_tasks.unwrap_or(d.max_waiting_tasks),
            max_robots: l.max_robots.unwrap_or(d.max_robots),
            map_budget: MapBudget {
                max_map_cells: l.max_map_cells.unwrap_or(d.map_budget.max_map_cells),
                max_policies: l.max_policies.unwrap_or(d.map_budget.max_policies),
            },
            pose_timeout: l.pose_timeout.unwrap_or(d.pose_timeout),
            obstacles: ObstacleParams {
                ttl: self.obstacles.ttl.unwrap_or(d.obstacles.ttl),
                horizon: self.obstacles.horizon.unwrap_or(d.obstacles.horizon),
            },
        };
        config.validate()?;
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> anyhow::Result<Settings> {
        Ok(toml::from_str(text)?)
    }

    /// The whole chain of causes, as navd prints it.
    fn message(e: anyhow::Error) -> String {
        format!("{e:#}")
    }

    #[test]
    fn the_default_config_builds_a_zenoh_config() {
        let c = ServiceConfig::default();
        c.validate().unwrap();
        c.zenoh_config().unwrap();
    }

    #[test]
    fn no_settings_resolve_to_the_defaults() {
        let c = Settings::default().resolve().unwrap();
        let d = ServiceConfig::default();
        assert_eq!(c.prefix, d.prefix);
        assert_eq!(c.map, d.map);
        assert_eq!(c.listen, ["tcp/127.0.0.1:7447"]);
        assert!(c.connect.is_empty());
        assert_eq!(c.mode, Mode::Peer);
        assert_eq!(c.database, None);
        assert_eq!(c.limits, Limits::default());
        assert_eq!(c.pose_timeout, 0.5);
        assert_eq!(
            (c.repertoire, c.composition),
            (Repertoire::Graceful, Composition::Graceful)
        );
        assert_eq!(
            (c.max_trees, c.max_finished_tasks, c.max_waiting_tasks),
            (d.max_trees, d.max_finished_tasks, d.max_waiting_tasks)
        );
        assert_eq!((c.map_budget, c.max_robots), (d.map_budget, d.max_robots));
        let z = c.zenoh_config().unwrap();
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
    }

    #[test]
    fn a_file_sets_every_key_and_relative_paths_follow_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.toml");
        std::fs::write(
            &path,
            r#"
prefix = "site-a/gracenav"
map = "maps/depot.yaml"
palette_cache = "/var/cache/gracenav/palette.json"
database = "navd.sqlite"
reference_period = 0.02

[planner]
repertoire = "stop_and_go"
composition = "prepares"

[limits]
max_finished_tasks = 10
max_waiting_tasks = 5
max_goals = 8
max_trees = 3
max_payload_bytes = 65536
pose_timeout = 0.25

[zenoh]
mode = "client"
connect = ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
"#,
        )
        .unwrap();
        let c = Settings::from_file(&path).unwrap().resolve().unwrap();
        assert_eq!(c.prefix, "site-a/gracenav");
        assert_eq!(c.map, dir.path().join("maps/depot.yaml"));
        assert_eq!(
            c.palette_cache,
            Some(PathBuf::from("/var/cache/gracenav/palette.json"))
        );
        assert_eq!(c.database, Some(dir.path().join("navd.sqlite")));
        assert_eq!(c.reference_period, 0.02);
        assert_eq!(
            (c.repertoire, c.composition),
            (Repertoire::StopAndGo, Composition::Prepares)
        );
        assert_eq!(
            (c.max_finished_tasks, c.max_waiting_tasks, c.max_trees),
            (10, 5, 3)
        );
        assert_eq!((c.limits.max_goals, c.limits.max_payload_bytes), (8, 65536));
        assert_eq!(c.pose_timeout, 0.25);
        assert_eq!(c.mode, Mode::Client);
        assert_eq!(c.connect, ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]);
        let z = c.zenoh_config().unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""client""#);
    }

    #[test]
    fn given_settings_override_the_file_key_by_key() {
        let file = parse(
            r#"
prefix = "from-file"
map = "file.yaml"
[limits]
max_trees = 3
[zenoh]
listen = ["tcp/127.0.0.1:7001"]
connect = ["tcp/127.0.0.1:7002"]
"#,
        )
        .unwrap();
        let flags = Settings {
            prefix: Some("from-flags".into()),
            zenoh: ZenohSettings {
                listen: Some(vec!["tcp/127.0.0.1:7003".into()]),
                ..Default::default()
            },
            ..Default::default()
        };
        let c = flags.over(file).resolve().unwrap();
        assert_eq!(c.prefix, "from-flags");
        assert_eq!(c.map, PathBuf::from("file.yaml"));
        assert_eq!(c.max_trees, 3);
        assert_eq!(c.listen, ["tcp/127.0.0.1:7003"]);
        assert_eq!(c.connect, ["tcp/127.0.0.1:7002"]);
    }

    #[test]
    fn an_unknown_key_is_an_error_naming_it() {
        for (text, key) in [
            ("prefx = \"gracenav\"", "prefx"),
            ("[limits]\nmax_tree = 3", "max_tree"),
            ("[zenoh]\nlisten_endpoints = []", "listen_endpoints"),
            ("[storage]\npath = \"x\"", "storage"),
            ("[planner]\nrepertory = \"graceful\"", "repertory"),
        ] {
            let e = message(parse(text).unwrap_err());
            assert!(e.contains(&format!("unknown field `{key}`")), "{text}: {e}");
        }
    }

    #[test]
    fn bad_values_are_errors_naming_them() {
        for (text, needle) in [
            ("[zenoh]\nmode = \"router\"", "router"),
            ("reference_period = \"fast\"", "reference_period"),
            ("[limits]\nmax_trees = -1", "max_trees"),
        ] {
            let e = message(parse(text).unwrap_err());
            assert!(e.contains(needle), "{text}: {e}");
        }
        for (text, needle) in [
            ("[limits]\nmax_trees = 0", "max_trees"),
            ("reference_period = -0.01", "period"),
            ("[limits]\npose_timeout = 0.0", "pose_timeout"),
            ("[limits]\npose_timeout = nan", "pose_timeout"),
            ("prefix = \"a/*\"", "prefix"),
        ] {
            let e = message(parse(text).unwrap().resolve().unwrap_err());
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn the_planner_table_picks_a_baseline_key_by_key_and_a_bad_value_names_the_choices() {
        let file = parse("[planner]\nrepertoire = \"stop_and_go\"\n").unwrap();
        let c = file.clone().resolve().unwrap();
        assert_eq!(
            (c.repertoire, c.composition),
            (Repertoire::StopAndGo, Composition::Graceful)
        );
        let flags = Settings {
            planner: PlannerSettings {
                composition: Some(Composition::Prepares),
                ..Default::default()
            },
            ..Default::default()
        };
        let c = flags.over(file).resolve().unwrap();
        assert_eq!(
            (c.repertoire, c.composition),
            (Repertoire::StopAndGo, Composition::Prepares)
        );
        for (text, choices) in [
            (
                "[planner]\nrepertoire = \"stop-and-go\"",
                "`graceful` or `stop_and_go`",
            ),
            (
                "[planner]\ncomposition = \"sequential\"",
                "`graceful` or `prepares`",
            ),
        ] {
            let e = message(parse(text).unwrap_err());
            assert!(
                e.contains("unknown variant") && e.contains(choices),
                "{text}: {e}"
            );
        }
    }

    #[test]
    fn a_bad_endpoint_is_an_error_naming_it() {
        for text in [
            "[zenoh]\nlisten = [\"nonsense\"]",
            "[zenoh]\nconnect = [\"tcp/127.0.0.1:7447\", \"nonsense\"]",
        ] {
            let e = message(parse(text).unwrap().resolve().unwrap_err());
            assert!(e.contains("\"nonsense\""), "{text}: {e}");
        }
        let c = ServiceConfig {
            mode: Mode::Client,
            ..Default::default()
        };
        assert!(c.validate().is_err(), "a client needs a router");
    }

    #[test]
    fn a_zenoh_file_is_the_base_and_given_keys_go_over_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("zenoh.json5");
        std::fs::write(
            &path,
            r#"{ mode: "client", connect: { endpoints: ["tcp/10.0.0.9:7447"] }, scouting: { multicast: { enabled: true } } }"#,
        )
        .unwrap();
        let file = Settings {
            zenoh: ZenohSettings {
                config: Some(path.clone()),
                ..Default::default()
            },
            ..Default::default()
        };
        let c = file.clone().resolve().unwrap();
        assert_eq!(c.mode, Mode::Client, "the file's mode");
        assert!(c.listen.is_empty() && c.connect.is_empty(), "{c:?}");
        let z = c.zenoh_config().unwrap();
        assert!(z.get_json("connect/endpoints").unwrap().contains("10.0.0.9"));
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");

        let flags = Settings {
            zenoh: ZenohSettings {
                connect: Some(vec!["tcp/10.0.0.1:7447".into()]),
                ..Default::default()
            },
            ..Default::default()
        };
        let z = flags.over(file).resolve().unwrap().zenoh_config().unwrap();
        let connect = z.get_json("connect/endpoints").unwrap();
        assert!(
            connect.contains("10.0.0.1") && !connect.contains("10.0.0.9"),
            "{connect}"
        );

        let missing = Settings {
            zenoh: ZenohSettings {
                config: Some(dir.path().join("absent.json5")),
                ..Default::default()
            },
            ..Default::default()
        };
        let e = message(missing.resolve().unwrap_err());
        assert!(e.contains("absent.json5"), "{e}");
    }

    #[test]
    fn the_example_config_parses_and_resolves() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("navd.example.toml");
        let c = Settings::from_file(&path).unwrap().resolve().unwrap();
        c.zenoh_config().unwrap();
        assert_eq!(c.prefix, "gracenav");
        assert!(c.map.ends_with("maps/lab.yaml"), "{}", c.map.display());
        assert!(c.database.is_some());
        assert_eq!(c.pose_timeout, ServiceConfig::default().pose_timeout);
    }
}
