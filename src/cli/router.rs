//! `navd router`: a Zenoh router for a site, until SIGINT or SIGTERM.
//!
//! This is what `zenohd` is without its plugins: a session opened in
//! `mode: "router"` ([`router_config`]). navd serve, the executors and the
//! clients then join as clients of it (`--mode client --connect EP`), and
//! every message between them goes through the router; routers connected to
//! each other (`--connect`) carry a deployment past one machine. Multicast
//! scouting is off, as everywhere in gracenav: name the endpoints.

use anyhow::Context;
use gracenav_link::{router_config, ZenohArgs, NAVD_ENDPOINT};

use super::serve::{init_logging, runtime, shutdown_signal};

/// Arguments of `navd router`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    zenoh: ZenohArgs,
}

impl Args {
    /// The router's Zenoh configuration.
    fn config(&self) -> anyhow::Result<zenoh::Config> {
        // The default endpoint is the one navd serve, navctl and simbot
        // connect to by default.
        let z = &self.zenoh;
        anyhow::ensure!(
            z.mode.is_none(),
            "--mode: navd router is a router; peers and clients connect to it"
        );
        let listen = match (z.listen.is_empty(), &z.zenoh_config) {
            (true, None) => vec![NAVD_ENDPOINT.to_owned()],
            _ => z.listen.clone(),
        };
        router_config(z.zenoh_config.as_deref(), &listen, &z.connect)
    }
}

/// Run the router until SIGINT or SIGTERM.
pub fn run(args: Args) -> anyhow::Result<()> {
    init_logging();
    let config = args.config()?;
    runtime()?.block_on(serve(config))
}

async fn serve(config: zenoh::Config) -> anyhow::Result<()> {
    // Read before zenoh takes the config, for the log line.
    let endpoints = |key: &str| config.get_json(key).unwrap_or_default();
    let (listen, connect) = (endpoints("listen/endpoints"), endpoints("connect/endpoints"));
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("opening the zenoh router")?;
    tracing::info!(zid = %session.zid(), listen, connect, "navd router running");
    shutdown_signal().await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("closing the zenoh router")
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        router: Args,
    }

    fn config(args: &[&str]) -> anyhow::Result<zenoh::Config> {
        Cli::try_parse_from(std::iter::once("router").chain(args.iter().copied()))?
            .router
            .config()
    }

    #[test]
    fn a_router_listens_on_loopback_by_default_and_on_what_it_is_given() {
        let z = config(&[]).unwrap();
        assert_eq!(z.get_json("mode").unwrap(), r#""router""#);
        assert!(z.get_json("listen/endpoints").unwrap().contains("127.0.0.1:7447"));
        let z = config(&["--listen", "tcp/127.0.0.1:7500", "--connect", "tcp/10.0.0.2:7447"]).unwrap();
        let listen = z.get_json("listen/endpoints").unwrap();
        assert!(listen.contains("7500") && !listen.contains("7447"), "{listen}");
        assert!(z.get_json("connect/endpoints").unwrap().contains("10.0.0.2"));
        let e = format!("{:#}", config(&["--listen", "nonsense"]).unwrap_err());
        assert!(e.contains("nonsense"), "{e}");
    }
}
