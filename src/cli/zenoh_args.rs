//! The Zenoh flags of the subcommands that join a deployment (`navd
//! serve`, `navd record`, `navd replay`): `--listen`, `--connect`,
//! `--mode` and `--zenoh-config`, defined once and flattened into each.

use std::path::PathBuf;

use anyhow::Context;

use figment::Figment;

use super::serve::given;
use crate::service::config::ZenohConfig;
use crate::service::Mode;

/// How a subcommand joins the Zenoh network.
#[derive(Debug, Clone, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoint to listen on (repeatable; peer mode) [default: navd
    /// serve tcp/127.0.0.1:7447; record and replay listen nowhere].
    #[arg(long = "listen", value_name = "EP")]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable): peers, or routers in
    /// client mode [default: record and replay tcp/127.0.0.1:7447, where
    /// navd serve listens].
    #[arg(long = "connect", value_name = "EP")]
    connect: Vec<String>,
    /// Join as an embedded peer or as a client of zenohd routers [default: peer].
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// A Zenoh JSON5 configuration to start from (TLS, access control); the
    /// mode and endpoints given here or in the file go over it.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    /// `flags` with the `[zenoh]` keys these flags give laid over them.
    pub fn over(&self, flags: Figment) -> Figment {
        let given_list = |v: &Vec<String>| (!v.is_empty()).then(|| v.clone());
        flags
            .merge(given("zenoh.mode", &self.mode))
            .merge(given("zenoh.listen", &given_list(&self.listen)))
            .merge(given("zenoh.connect", &given_list(&self.connect)))
            .merge(given("zenoh.config", &self.zenoh_config))
    }

    /// The session of a participant beside navd (a recorder, a replay):
    /// built as navd builds its own ([`ZenohConfig::session`]), but
    /// listening nowhere unless told to and, without endpoints or a Zenoh
    /// file, connecting to where navd serve listens by default.
    pub fn participant_config(&self) -> anyhow::Result<zenoh::Config> {
        let connect = match (self.connect.is_empty(), &self.zenoh_config) {
            (true, None) => ZenohConfig::default().listen(),
            _ => self.connect.clone(),
        };
        ZenohConfig {
            mode: self.mode,
            listen: Some(self.listen.clone()),
            connect: Some(connect),
            config: self.zenoh_config.clone(),
        }
        .session()
    }

    /// Open the session of [`participant_config`](Self::participant_config).
    pub async fn open_participant(&self) -> anyhow::Result<zenoh::Session> {
        let config = self.participant_config()?;
        zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!(e))
            .context("opening the zenoh session")
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        zenoh: ZenohArgs,
    }

    fn config(args: &[&str]) -> anyhow::Result<zenoh::Config> {
        Cli::try_parse_from(std::iter::once("record").chain(args.iter().copied()))?
            .zenoh
            .participant_config()
    }

    #[test]
    fn a_participant_connects_to_navd_and_listens_nowhere_unless_told() {
        let z = config(&[]).unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""peer""#);
        assert!(z
            .get_json("connect/endpoints")
            .unwrap()
            .contains("127.0.0.1:7447"));
        let listen = z.get_json("listen/endpoints").unwrap();
        assert!(!listen.contains("tcp/"), "{listen}");
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
        let z = config(&[
            "--mode",
            "client",
            "--connect",
            "tcp/10.0.0.2:7447",
            "--listen",
            "tcp/127.0.0.1:7600",
        ])
        .unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""client""#);
        let connect = z.get_json("connect/endpoints").unwrap();
        assert!(
            connect.contains("10.0.0.2") && !connect.contains("127.0.0.1"),
            "{connect}"
        );
        let listen = z.get_json("listen/endpoints").unwrap();
        assert!(!listen.contains("tcp/"), "a client listens nowhere: {listen}");
    }

    #[test]
    fn a_bad_endpoint_is_named() {
        let e = format!("{:#}", config(&["--connect", "no-protocol"]).unwrap_err());
        assert!(e.contains("no-protocol"), "{e}");
    }
}
