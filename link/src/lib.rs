//! How a gracenav process reaches navd over Zenoh, without the server:
//! the session configurations every participant (navd serve, navd router,
//! simbot, navctl, a recorder) is built from, and the queries a client asks
//! navd. A client such as navctl depends on this crate and on
//! `gracenav-proto` only, not on the planner behind navd.
//!
//! - [`config`]: [`Mode`] and the Zenoh configurations: multicast scouting
//!   off and explicit endpoints always, so a session opens in milliseconds
//!   and never listens on every interface (ZENOH.md).
//! - [`args`]: [`ZenohArgs`], the connection flags (`--listen`,
//!   `--connect`, `--mode`, `--zenoh-config`) every program flattens.
//! - [`client`]: one query and its one reply, and the waits for navd to
//!   serve and to know a robot.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod args;
pub mod client;
pub mod config;

pub use args::ZenohArgs;
pub use client::{navd_shows, query, robot_status, wait_robot_known, wait_serving, watch_navd};
pub use config::{
    check_endpoints, file_mode, mode_or_file, participant_config, router_config, session_config, Mode,
    NAVD_ENDPOINT,
};
