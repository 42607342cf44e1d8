//! Every message, one file per concern. Which key each travels on is in
//! [`keys`](crate::keys) and the README.
//!
//! - [`pose`]: executor → navd state reports.
//! - [`switch`]: navd → executor policies and reference samples.
//! - [`event`]: navd → clients task events.
//! - [`task`]: task submit, cancel and status, and their replies.
//! - [`map`]: map get and put, and their replies.

pub mod event;
pub mod map;
pub mod pose;
pub mod switch;
pub mod task;
