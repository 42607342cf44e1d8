//! gracenav: graceful navigation for balancing mobile robots, after
//! *Integrated Planning and Control for Graceful Navigation of
//! Shape-Accelerated Underactuated Balancing Mobile Robots* (Nagarajan,
//! Kantor, Hollis).
//!
//! Instead of planning a path and hoping a controller can follow it, gracenav
//! plans in the space of **motion policies**: a feasible trajectory, a feedback
//! law and a verified funnel. Policies are placed on a map, linked by the
//! *gracefully prepares* relation, and a single-goal tree tells every policy
//! how to reach the goal fastest; a hybrid supervisor switches policies as the
//! robot moves.
//!
//! # Layout
//!
//! The modules follow the data flow, offline stages first:
//!
//! - [`model`]: the planar ballbot per axis: parameters, nonlinear dynamics,
//!   RK4, linearisation.
//! - [`primitive`]: feasible trajectories from nonic flat outputs; the
//!   primitive set Σ(d).
//! - [`feedback`]: the feedback law, an LQR from the discrete Riccati equation.
//! - [`sim`]: the closed loop (model + law) that verification, tests and
//!   `simbot` all step.
//! - [`funnel`]: start, goal and outer domains; sizing and verification by
//!   closed-loop simulation.
//! - [`palette`]: the unique policies Π(Σ), built in parallel and cached in a
//!   versioned file.
//! - [`map`]: bounds and obstacles (ROS map_server or shapes YAML) and the
//!   clearance field.
//! - [`library`]: policies placed on a map's grid where D' is clear; coverage.
//! - [`graph`]: the gracefully prepares graph, by hashing trim states.
//! - [`tree`]: single-goal Dijkstra trees: cost to go and next policy, and
//!   their repair when obstacles block or free nodes.
//! - [`obstacle`]: dynamic obstacles, swept over a horizon, and the library
//!   nodes they block.
//! - [`connector`]: connector policies computed on demand, from any measured
//!   state into a tree and from the library to rest exactly at a goal.
//! - [`supervisor`]: the hybrid controller that decides switches per robot.
//! - [`route`]: a task's trees, one per goal, the order and loops of a
//!   patrol's goals, and their repair for the obstacles of an overlay.
//! - [`runner`]: one task run along its route: the supervisor leg by leg,
//!   as typed steps (switches, balances, goals reached, done).
//! - [`executor`]: the robot's side of a switch stream.
//! - [`offline`]: a task runner + executor + model, closed loop with no
//!   network.
//! - [`metrics`]: time to goal, reference acceleration jumps, closed-loop
//!   jerk and lean of a run, offline or from an executor's log.
//! - [`record`]: MCAP recordings of a run, a channel per key with its
//!   message's JSON Schema, and reading them back.
//! - [`view`]: what Foxglove shows of a run (map grid, robots, funnels,
//!   obstacles) in Foxglove's own schemas, made from the messages.
//!
//! Everything above is pure and synchronous: no network, no async, no global
//! state. Around it:
//!
//! - [`service`]: `navd serve`, the async shell that moves messages between
//!   Zenoh and the core (and the task store).
//! - [`simbot`]: the simulated ballbot, an executor over Zenoh.
//! - [`cli`]: the `navd` subcommands, `navd demo` among them.
//! - [`plot`]: SVG figures in the paper's style.
#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod chunked;
pub mod connector;
pub mod executor;
pub mod feedback;
pub mod funnel;
pub mod graph;
pub mod library;
pub mod map;
pub mod metrics;
pub mod model;
pub mod obstacle;
pub mod offline;
pub mod palette;
pub mod primitive;
pub mod record;
pub mod route;
pub mod runner;
pub mod sim;
pub mod supervisor;
pub mod tree;
pub mod view;

pub mod cli;
pub mod plot;
pub mod service;
pub mod simbot;
