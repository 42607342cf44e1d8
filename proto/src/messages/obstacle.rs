//! What obstacle sources report: `{p}/obstacles/{source}`.
//!
//! A source (a camera, a people tracker, a script) puts its whole current
//! list of obstacles on its own key; navd plans around every source's
//! obstacles on top of the map. Each update replaces the source's previous
//! list, and an empty list clears it.

use std::collections::HashMap;

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize};

use crate::codec::Message;
use crate::echo::Echo;
use crate::error::{ErrorCode, ProtoError};
use crate::ids::{ObstacleId, SourceId};
use crate::messages::open_variants;
use crate::validate::{ensure, Limits, Validate};

/// The most obstacles in one [`ObstacleUpdate`]. A site with more splits
/// them over several sources.
pub const MAX_OBSTACLES: usize = 256;

/// The largest [`ObstacleUpdate`] navd reads, as sent (bytes): 256 KiB,
/// ample for [`MAX_OBSTACLES`] obstacles with the longest ids and every
/// number at full precision, pretty-printed. A larger one is dropped
/// unread.
pub const MAX_OBSTACLE_UPDATE_BYTES: usize = 256 << 10;

/// The largest radius, and the largest half extent, of an obstacle (m).
pub const MAX_OBSTACLE_EXTENT: f64 = 50.0;

/// The farthest an obstacle's centre may lie from the map's origin, on
/// each axis (m): the bound of every coordinate of a shapes map.
pub const MAX_OBSTACLE_COORDINATE: f64 = 1e6;

/// The fastest an obstacle may move, on each axis (m/s).
pub const MAX_OBSTACLE_SPEED: f64 = 10.0;

/// The longest `ttl` of an obstacle (s): an hour.
pub const MAX_OBSTACLE_TTL: f64 = 3600.0;

/// Source → navd on `{p}/obstacles/{source}` (a put): the source's whole
/// current list of obstacles, in the map frame. The source is the
/// `{source}` of the key.
///
/// Each update replaces the source's previous list; an empty list clears
/// it. An update is at most 256 KiB ([`MAX_OBSTACLE_UPDATE_BYTES`]). navd measures each obstacle's age from when it *receives* the
/// update, on its own clock, so no clocks need to agree (as for switches):
/// an obstacle lasts its `ttl`, or navd's `[obstacles] ttl` (2 s unless
/// configured) if it has none, unless a later update of its source
/// replaces it first. A source that keeps seeing an obstacle re-sends it
/// well within its ttl. When a source's liveliness token on the same key
/// goes, navd forgets the source's obstacles at once.
///
/// A moving obstacle is taken to block the space it sweeps at its
/// `velocity` over navd's `[obstacles] horizon` (2 s unless configured),
/// from where the update puts it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct ObstacleUpdate {
    /// The source's obstacles, at most 256 ([`MAX_OBSTACLES`]), their ids
    /// unique; empty to clear the source's list.
    pub obstacles: Vec<Obstacle>,
}

/// One obstacle as its source sees it now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Obstacle {
    /// The obstacle's id, unique within the update; events name it
    /// `"{source}/{id}"` ([`obstacle_name`]).
    pub id: ObstacleId,
    /// Where it is and how big.
    pub shape: ObstacleShape,
    /// Its velocity `[vx, vy]` in the map frame (m/s), each component at
    /// most 10 in magnitude; `[0, 0]` (at rest) if absent.
    #[serde(default, skip_serializing_if = "at_rest")]
    pub velocity: [f64; 2],
    /// How long it lasts after navd receives the update (s), in (0, 3600];
    /// if absent, navd's configured `[obstacles] ttl` (2 s by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ttl: Option<f64>,
}

fn at_rest(velocity: &[f64; 2]) -> bool {
    *velocity == [0.0, 0.0]
}

/// An obstacle's outline: exactly one of `{"circle": {…}}` or
/// `{"box": {…}}`, spelt as in a shapes map (`maps/README.md`). Its
/// lengths are positive and at most 50 m, its centre within ±10⁶ m.
/// Unknown fields beside the shape are ignored, as everywhere in the
/// protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(transform = open_variants)]
pub enum ObstacleShape {
    /// A disc.
    Circle {
        /// Its centre `[x, y]` in the map frame (m).
        center: [f64; 2],
        /// Its radius (m), in (0, 50].
        radius: f64,
    },
    /// An axis-aligned rectangle `2·hx × 2·hy` around `center`.
    Box {
        /// Its centre `[x, y]` in the map frame (m).
        center: [f64; 2],
        /// Half its size along x and y, `[hx, hy]` (m), each in (0, 50].
        half_extents: [f64; 2],
    },
}

impl ObstacleShape {
    /// The shape's centre `[x, y]` in the map frame (m).
    pub fn center(&self) -> [f64; 2] {
        match *self {
            ObstacleShape::Circle { center, .. } | ObstacleShape::Box { center, .. } => center,
        }
    }
}

impl<'de> Deserialize<'de> for ObstacleShape {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        struct Circle {
            center: [f64; 2],
            radius: f64,
        }

        #[derive(Deserialize)]
        struct AxisBox {
            center: [f64; 2],
            half_extents: [f64; 2],
        }

        /// Both spellings at once: serde's own enum decoding would refuse
        /// any field beside the shape's, and say nothing helpful when both
        /// or neither are given.
        #[derive(Deserialize)]
        struct Shape {
            circle: Option<Circle>,
            #[serde(rename = "box")]
            axis_box: Option<AxisBox>,
        }

        match Shape::deserialize(d)? {
            Shape {
                circle: Some(Circle { center, radius }),
                axis_box: None,
            } => Ok(ObstacleShape::Circle { center, radius }),
            Shape {
                circle: None,
                axis_box: Some(AxisBox { center, half_extents }),
            } => Ok(ObstacleShape::Box { center, half_extents }),
            Shape {
                circle: Some(_),
                axis_box: Some(_),
            } => Err(serde::de::Error::custom(
                "a shape has both `circle` and `box`: give exactly one (two shapes are two obstacles)",
            )),
            Shape {
                circle: None,
                axis_box: None,
            } => Err(serde::de::Error::custom(
                "a shape needs `circle` ({\"center\": [x, y], \"radius\": r}) or `box` ({\"center\": [x, y], \"half_extents\": [hx, hy]})",
            )),
        }
    }
}

/// How events and logs name an obstacle: `"{source}/{id}"`.
pub fn obstacle_name(source: &SourceId, id: &ObstacleId) -> String {
    format!("{source}/{id}")
}

impl Validate for ObstacleUpdate {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        let n = self.obstacles.len();
        ensure(n <= MAX_OBSTACLES, || {
            format!(
                "{n} obstacles in one update, more than the limit of {MAX_OBSTACLES}: split them over several sources"
            )
        })?;
        let mut seen: HashMap<&ObstacleId, usize> = HashMap::with_capacity(n);
        for (i, o) in self.obstacles.iter().enumerate() {
            if let Some(first) = seen.insert(&o.id, i) {
                return Err(ProtoError::new(
                    ErrorCode::BadRequest,
                    format!(
                        "obstacles[{i}] has the id {} of obstacles[{first}]: ids are unique within an update",
                        Echo(o.id.as_str())
                    ),
                ));
            }
            o.check().map_err(|why| {
                ProtoError::new(
                    ErrorCode::BadRequest,
                    format!("obstacles[{i}] ({}): {why}", Echo(o.id.as_str())),
                )
            })?;
        }
        Ok(())
    }
}

impl Obstacle {
    /// What is wrong with the obstacle's values, if anything.
    fn check(&self) -> Result<(), String> {
        let (name, center) = match &self.shape {
            ObstacleShape::Circle { center, radius } => {
                extent("shape.circle.radius", *radius)?;
                ("circle", center)
            }
            ObstacleShape::Box { center, half_extents } => {
                for (k, h) in half_extents.iter().enumerate() {
                    extent(&format!("shape.box.half_extents[{k}]"), *h)?;
                }
                ("box", center)
            }
        };
        for (k, c) in center.iter().enumerate() {
            if c.is_nan() || c.abs() > MAX_OBSTACLE_COORDINATE {
                return Err(format!(
                    "shape.{name}.center[{k}] = {c} m is farther than {MAX_OBSTACLE_COORDINATE} m from the map's origin: positions are in metres in the map frame"
                ));
            }
        }
        for (k, v) in self.velocity.iter().enumerate() {
            if v.is_nan() || v.abs() > MAX_OBSTACLE_SPEED {
                return Err(format!(
                    "velocity[{k}] = {v} m/s is faster than the limit of {MAX_OBSTACLE_SPEED} m/s: velocities are in m/s in the map frame"
                ));
            }
        }
        match self.ttl {
            Some(ttl) if ttl.is_nan() || ttl <= 0.0 || ttl > MAX_OBSTACLE_TTL => Err(format!(
                "ttl = {ttl} s is not in (0, {MAX_OBSTACLE_TTL}] s: leave it out for navd's default; to remove an obstacle now, send an update without it"
            )),
            _ => Ok(()),
        }
    }
}

/// `Ok` if a radius or half extent `value` is in (0, [`MAX_OBSTACLE_EXTENT`]].
fn extent(name: &str, value: f64) -> Result<(), String> {
    if value.is_nan() || value <= 0.0 {
        Err(format!("{name} must be positive, got {value} m"))
    } else if value > MAX_OBSTACLE_EXTENT {
        Err(format!(
            "{name} = {value} m is larger than the limit of {MAX_OBSTACLE_EXTENT} m: cover a larger obstacle with several"
        ))
    } else {
        Ok(())
    }
}

impl Message for ObstacleUpdate {}
