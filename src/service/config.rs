//! What `navd serve` is configured with, and the Zenoh configuration it
//! derives: multicast scouting off and explicit endpoints always, so a
//! session opens in milliseconds and never listens on every interface
//! (ZENOH.md).

use std::path::PathBuf;

use anyhow::Context;
use gracenav_proto::Limits;

/// How a gracenav process (navd, navctl) joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Mode {
    /// An embedded peer: listens on its endpoints, connects to others directly.
    #[default]
    Peer,
    /// A client of `zenohd` routers (the `connect` endpoints): how a site scales.
    Client,
}

/// A Zenoh session configuration in `mode` with exactly these endpoints and
/// multicast scouting off (ZENOH.md: a peer given no listen endpoints would
/// listen on every interface; an explicitly empty list listens nowhere).
pub fn session_config(mode: Mode, listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    let mut set = |key: &str, value: serde_json::Value| {
        config
            .insert_json5(key, &value.to_string())
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("zenoh config {key} = {value}"))
    };
    set("mode", mode.as_str().into())?;
    set("scouting/multicast/enabled", false.into())?;
    set("listen/endpoints", listen.into())?;
    set("connect/endpoints", connect.into())?;
    Ok(config)
}

impl Mode {
    /// The name zenoh's configuration uses.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// Everything the service needs to start.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Key prefix of every key (`gracenav`); see `proto/README.md`.
    pub prefix: String,
    /// The map to plan on (shapes or ROS map_server YAML).
    pub map: PathBuf,
    /// The palette file; `None` for the default cache path.
    pub palette_cache: Option<PathBuf>,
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
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            prefix: gracenav_proto::keys::DEFAULT_PREFIX.to_owned(),
            map: PathBuf::from("maps/lab.yaml"),
            palette_cache: None,
            listen: vec!["tcp/127.0.0.1:7447".to_owned()],
            connect: Vec::new(),
            mode: Mode::Peer,
            reference_period: 0.01,
            limits: Limits::default(),
            max_trees: 64,
            max_finished_tasks: 1024,
        }
    }
}

impl ServiceConfig {
    /// The Zenoh session configuration: the mode, explicit endpoints and
    /// multicast scouting off. A client has no listen endpoints.
    pub fn zenoh_config(&self) -> anyhow::Result<zenoh::Config> {
        let listen: &[String] = if self.mode == Mode::Peer {
            &self.listen
        } else {
            &[]
        };
        session_config(self.mode, listen, &self.connect)
    }

    /// Check what the types cannot: a usable prefix, period and endpoints.
    pub fn validate(&self) -> anyhow::Result<()> {
        gracenav_proto::Keys::new(&self.prefix).with_context(|| format!("key prefix {:?}", self.prefix))?;
        anyhow::ensure!(
            self.reference_period.is_finite() && self.reference_period > 0.0,
            "the reference sample period must be positive, got {}",
            self.reference_period
        );
        anyhow::ensure!(self.max_trees >= 1, "keep at least one tree");
        match self.mode {
            Mode::Peer => anyhow::ensure!(
                !self.listen.is_empty(),
                "a peer needs a listen endpoint (else zenoh listens on every interface)"
            ),
            Mode::Client => {
                anyhow::ensure!(!self.connect.is_empty(), "a client needs a router to connect to")
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_builds_a_zenoh_config() {
        let c = ServiceConfig::default();
        c.validate().unwrap();
        c.zenoh_config().unwrap();
    }

    #[test]
    fn a_client_needs_a_router_and_a_bad_endpoint_is_reported() {
        let c = ServiceConfig {
            mode: Mode::Client,
            ..Default::default()
        };
        assert!(c.validate().is_err());
        let c = ServiceConfig {
            listen: vec!["nonsense".into()],
            ..Default::default()
        };
        assert!(c.zenoh_config().is_err());
    }
}
