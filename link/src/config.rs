//! The Zenoh configuration of every gracenav participant: multicast
//! scouting off and explicit endpoints always, so a session opens in
//! milliseconds and never listens on every interface (ZENOH.md). navd
//! serve builds its own from its settings (`gracenav::service::config`);
//! clients build theirs here with the same rules.

use std::path::Path;
use std::str::FromStr;

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// Where navd serve listens unless told otherwise, and so where its
/// clients connect by default: loopback only, zenoh's usual port.
pub const NAVD_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// How a gracenav process (navd, navctl) joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// An embedded peer: listens on its endpoints, connects to others directly.
    #[default]
    Peer,
    /// A client of `zenohd` routers (the `connect` endpoints): how a site scales.
    Client,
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

/// A Zenoh session configuration in `mode` with exactly these endpoints and
/// multicast scouting off (ZENOH.md: a peer given no listen endpoints would
/// listen on every interface; an explicitly empty list listens nowhere).
pub fn session_config(mode: Mode, listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    set(&mut config, "listen/endpoints", listen.into())?;
    set(&mut config, "connect/endpoints", connect.into())?;
    restrict(&mut config, mode.as_str())?;
    Ok(config)
}

/// The session configuration of a participant (navd serve, simbot,
/// navctl, a recorder): the Zenoh file `file` if there is one (TLS, a
/// login, …; else zenoh's defaults), then `mode`, the endpoints and
/// multicast scouting off. A client has no listen endpoints; with a file,
/// an empty list keeps the file's.
pub fn participant_config(
    file: Option<&Path>,
    mode: Mode,
    listen: &[String],
    connect: &[String],
) -> anyhow::Result<zenoh::Config> {
    let listen: &[String] = if mode == Mode::Peer { listen } else { &[] };
    let mut config = over_file(file, listen, connect)?;
    restrict(&mut config, mode.as_str())?;
    Ok(config)
}

/// The configuration of `navd router`: a Zenoh router (what `zenohd` is,
/// without plugins) listening on `listen` and linked to the other routers
/// in `connect`, over the Zenoh file `base` if one is given (TLS, access
/// control; its endpoints are kept where these lists are empty). Multicast
/// scouting is off and the router does not wait `scouting/delay` before
/// serving, so it opens in milliseconds (ZENOH.md).
///
/// A router is not a [`Mode`]: navd serve, navctl and simbot join a network,
/// they never route one. It is built here all the same, on the helpers the
/// participants' configurations use, so that both follow one set of rules.
pub fn router_config(
    base: Option<&Path>,
    listen: &[String],
    connect: &[String],
) -> anyhow::Result<zenoh::Config> {
    anyhow::ensure!(
        base.is_some() || !listen.is_empty(),
        "a router needs a listen endpoint (else zenoh listens on every interface)"
    );
    check_endpoints("listen", listen)?;
    check_endpoints("connect", connect)?;
    let mut config = over_file(base, listen, connect)?;
    restrict(&mut config, "router")?;
    set(&mut config, "scouting/delay", 0.into())?;
    Ok(config)
}

/// Every endpoint in `endpoints` (of the `key` list) parses, or the error
/// names the first that does not.
pub fn check_endpoints(key: &str, endpoints: &[String]) -> anyhow::Result<()> {
    for endpoint in endpoints {
        zenoh::config::EndPoint::from_str(endpoint)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("zenoh {key} endpoint {endpoint:?}"))?;
    }
    Ok(())
}

/// The mode a participant joins in: `given`, else the Zenoh file's, else peer.
pub fn mode_or_file(given: Option<Mode>, file: Option<&Path>) -> anyhow::Result<Mode> {
    let from_file = match (given, file) {
        (None, Some(path)) => file_mode(path)?,
        _ => None,
    };
    Ok(given.or(from_file).unwrap_or_default())
}

/// The mode a Zenoh file asks for, if it names one navd can run in.
pub fn file_mode(path: &Path) -> anyhow::Result<Option<Mode>> {
    let mode = zenoh_file(path)?
        .get_json("mode")
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("zenoh configuration {}: mode", path.display()))?;
    match serde_json::from_str::<Option<String>>(&mode)?.as_deref() {
        None => Ok(None),
        Some("peer") => Ok(Some(Mode::Peer)),
        Some("client") => Ok(Some(Mode::Client)),
        Some(other) => anyhow::bail!(
            "zenoh configuration {}: mode {other:?}: navd runs as a peer or a client",
            path.display()
        ),
    }
}

/// The Zenoh file `file` (else zenoh's defaults) with `listen` and
/// `connect` laid over its endpoints; with a file, an empty list keeps the
/// file's.
fn over_file(file: Option<&Path>, listen: &[String], connect: &[String]) -> anyhow::Result<zenoh::Config> {
    let mut config = match file {
        Some(path) => zenoh_file(path)?,
        None => zenoh::Config::default(),
    };
    for (key, endpoints) in [("listen", listen), ("connect", connect)] {
        if file.is_none() || !endpoints.is_empty() {
            set(&mut config, &format!("{key}/endpoints"), endpoints.into())?;
        }
    }
    Ok(config)
}

/// Set the mode (zenoh's name for it) and turn multicast scouting off:
/// peers and routers are named by endpoints, never discovered.
fn restrict(config: &mut zenoh::Config, mode: &str) -> anyhow::Result<()> {
    set(config, "mode", mode.into())?;
    set(config, "scouting/multicast/enabled", false.into())
}

/// Set `key` to `value`; an error names both, so a bad endpoint or file is
/// found by its key.
fn set(config: &mut zenoh::Config, key: &str, value: serde_json::Value) -> anyhow::Result<()> {
    config
        .insert_json5(key, &value.to_string())
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("zenoh config {key} = {value}"))
}

/// The Zenoh JSON5 file at `path`, the error naming it.
fn zenoh_file(path: &Path) -> anyhow::Result<zenoh::Config> {
    zenoh::Config::from_file(path)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("zenoh configuration {}", path.display()))
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    /// The whole chain of causes, as navd prints it.
    fn message(e: anyhow::Error) -> String {
        format!("{e:#}")
    }

    /// A Zenoh file of `text` in a directory of its own (removed when the
    /// first is dropped); multicast scouting is on in every file a test
    /// writes, so that each shows it is turned off over the file.
    fn zenoh_file_of(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("zenoh.json5");
        std::fs::write(&path, text).unwrap();
        (dir, path)
    }

    #[test]
    fn a_session_config_has_exactly_its_endpoints_and_no_scouting() {
        let listen = [NAVD_ENDPOINT.to_owned()];
        let z = session_config(Mode::Peer, &listen, &[]).unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""peer""#);
        assert!(z.get_json("listen/endpoints").unwrap().contains("127.0.0.1:7447"));
        assert_eq!(z.get_json("connect/endpoints").unwrap(), "[]");
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
    }

    #[test]
    fn a_client_participant_listens_nowhere_and_a_file_keeps_its_endpoints() {
        let listen = ["tcp/127.0.0.1:7600".to_owned()];
        let connect = ["tcp/10.0.0.2:7447".to_owned()];
        let z = participant_config(None, Mode::Client, &listen, &connect).unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""client""#);
        assert_eq!(z.get_json("listen/endpoints").unwrap(), "[]");
        assert!(z.get_json("connect/endpoints").unwrap().contains("10.0.0.2"));

        let (_dir, path) = zenoh_file_of(
            r#"{ listen: { endpoints: ["tcp/127.0.0.1:7601"] }, scouting: { multicast: { enabled: true } } }"#,
        );
        let z = participant_config(Some(&path), Mode::Peer, &[], &[]).unwrap();
        assert!(
            z.get_json("listen/endpoints").unwrap().contains("7601"),
            "the file's"
        );
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(file_mode(&path).unwrap(), None, "the file names no mode");
    }

    #[test]
    fn a_file_mode_navd_cannot_run_in_is_an_error_naming_it() {
        let (dir, path) = zenoh_file_of(r#"{ mode: "router" }"#);
        let e = message(file_mode(&path).unwrap_err());
        assert!(e.contains("\"router\"") && e.contains("peer or a client"), "{e}");
        let e = message(file_mode(&dir.path().join("absent.json5")).unwrap_err());
        assert!(e.contains("absent.json5"), "{e}");
    }

    #[test]
    fn a_router_config_routes_on_its_endpoints_without_scouting() {
        let listen = ["tcp/127.0.0.1:7447".to_owned()];
        let z = router_config(None, &listen, &[]).unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""router""#);
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(z.get_json("scouting/delay").unwrap(), "0");
        assert!(z.get_json("listen/endpoints").unwrap().contains("127.0.0.1:7447"));
        let e = message(router_config(None, &[], &[]).unwrap_err());
        assert!(e.contains("listen endpoint"), "{e}");
        let e = message(router_config(None, &listen, &["nonsense".to_owned()]).unwrap_err());
        assert!(e.contains("\"nonsense\""), "{e}");

        let (_dir, path) = zenoh_file_of(
            r#"{ listen: { endpoints: ["tcp/127.0.0.1:7999"] }, scouting: { multicast: { enabled: true } } }"#,
        );
        let z = router_config(Some(&path), &[], &[]).unwrap();
        assert!(
            z.get_json("listen/endpoints").unwrap().contains("7999"),
            "the file's"
        );
        assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
    }
}
