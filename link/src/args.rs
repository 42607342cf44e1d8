//! The connection flags of every gracenav program (`navd serve`, `navd
//! record`, `navd replay`, `navd router`, simbot, navctl): `--listen`,
//! `--connect`, `--mode` and `--zenoh-config`, defined once and flattened
//! into each.

use std::path::PathBuf;

use anyhow::Context;

use crate::config::{mode_or_file, participant_config, Mode, NAVD_ENDPOINT};

/// How a program joins the Zenoh network. Each program reads the flags for
/// its role: navd serve lays them over its `[zenoh]` keys; every other
/// participant takes [`ZenohArgs::participant_config`].
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoint to listen on (repeatable; peer mode) [default: navd
    /// serve and navd router tcp/127.0.0.1:7447; the others listen nowhere;
    /// the Zenoh file's with --zenoh-config].
    #[arg(long = "listen", value_name = "EP", global = true)]
    pub listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable): navd, other peers, or
    /// routers in client mode [default: navd serve and navd router none; the
    /// others tcp/127.0.0.1:7447, where navd serve listens; the Zenoh file's
    /// with --zenoh-config].
    #[arg(long = "connect", value_name = "EP", global = true)]
    pub connect: Vec<String>,
    /// Join as an embedded peer or as a client of zenohd routers [default:
    /// the Zenoh file's mode, else peer].
    #[arg(long, value_enum, global = true)]
    pub mode: Option<Mode>,
    /// A Zenoh JSON5 configuration to start from (TLS, a login, access
    /// control); the mode and endpoints given here go over it.
    #[arg(long = "zenoh-config", value_name = "FILE", global = true)]
    pub zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    /// The mode given, else the Zenoh file's, else peer.
    pub fn mode(&self) -> anyhow::Result<Mode> {
        mode_or_file(self.mode, self.zenoh_config.as_deref())
    }

    /// Where a participant connects: the endpoints given; without them, the
    /// Zenoh file's if there is one, else where navd serve listens.
    pub fn participant_connect(&self) -> Vec<String> {
        match (self.connect.is_empty(), &self.zenoh_config) {
            (true, None) => vec![NAVD_ENDPOINT.to_owned()],
            _ => self.connect.clone(),
        }
    }

    /// The session configuration of a participant beside navd (simbot,
    /// navctl, a recorder, a replay): built as navd builds its own
    /// ([`participant_config`]), listening nowhere unless told to and
    /// connecting to [`participant_connect`](Self::participant_connect).
    pub fn participant_config(&self) -> anyhow::Result<zenoh::Config> {
        participant_config(
            self.zenoh_config.as_deref(),
            self.mode()?,
            &self.listen,
            &self.participant_connect(),
        )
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

    fn args(flags: &[&str]) -> ZenohArgs {
        Cli::try_parse_from(std::iter::once("participant").chain(flags.iter().copied()))
            .unwrap()
            .zenoh
    }

    #[test]
    fn a_participant_connects_to_navd_and_listens_nowhere_unless_told() {
        let z = args(&[]).participant_config().unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""peer""#);
        assert!(z
            .get_json("connect/endpoints")
            .unwrap()
            .contains("127.0.0.1:7447"));
        let listen = z.get_json("listen/endpoints").unwrap();
        assert!(!listen.contains("tcp/"), "{listen}");
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");

        let z = args(&[
            "--mode",
            "client",
            "--connect",
            "tcp/10.0.0.2:7447",
            "--connect",
            "tcp/10.0.0.3:7447",
            "--listen",
            "tcp/127.0.0.1:7600",
        ])
        .participant_config()
        .unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""client""#);
        let connect = z.get_json("connect/endpoints").unwrap();
        assert!(
            connect.contains("10.0.0.2") && connect.contains("10.0.0.3") && !connect.contains("127.0.0.1"),
            "{connect}"
        );
        let listen = z.get_json("listen/endpoints").unwrap();
        assert!(!listen.contains("7600"), "a client listens nowhere: {listen}");

        let z = args(&["--listen", "unixsock-stream//tmp/gracenav-test.sock"])
            .participant_config()
            .unwrap();
        assert!(z
            .get_json("listen/endpoints")
            .unwrap()
            .contains("gracenav-test.sock"));
    }

    #[test]
    fn a_zenoh_file_gives_the_mode_and_endpoints_the_flags_leave_out() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("zenoh.json5");
        std::fs::write(
            &path,
            r#"{ mode: "client", connect: { endpoints: ["tcp/10.0.0.9:7447"] } }"#,
        )
        .unwrap();
        let file = path.to_str().unwrap();
        let given = args(&["--zenoh-config", file]);
        assert_eq!(given.mode().unwrap(), Mode::Client);
        let z = given.participant_config().unwrap();
        assert!(z.get_json("connect/endpoints").unwrap().contains("10.0.0.9"));
        let z = args(&[
            "--zenoh-config",
            file,
            "--mode",
            "peer",
            "--connect",
            "tcp/10.0.0.1:7447",
        ])
        .participant_config()
        .unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""peer""#);
        let connect = z.get_json("connect/endpoints").unwrap();
        assert!(
            connect.contains("10.0.0.1") && !connect.contains("10.0.0.9"),
            "{connect}"
        );
    }

    #[test]
    fn a_bad_endpoint_is_named() {
        let e = format!(
            "{:#}",
            args(&["--connect", "nonsense"]).participant_config().unwrap_err()
        );
        assert!(e.contains("nonsense"), "{e}");
    }
}
