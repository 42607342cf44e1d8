//! The obstacles sources report on `{p}/obstacles/{source}`, as navd keeps
//! them: each source's last list, every obstacle until its time to live
//! passes or its source's liveliness token goes ([`Board`]); and what the
//! planner made of them, the swept obstacles and the nodes they block
//! ([`Overlay`]), which every route carries with the trees repaired for it.

use std::collections::HashMap;
use std::sync::{Arc, OnceLock};

use gracenav_proto::{obstacle_name, ObstacleShape, ObstacleUpdate, SourceId, MAX_LISTED_OBSTACLES};

use crate::library::Library;
use crate::obstacle::{Blocked, Obstacle, Obstacles};

/// One obstacle as received.
#[derive(Debug, Clone)]
struct Reported {
    obstacle: Obstacle,
    /// When navd received it (navd's clock, s).
    received: f64,
    /// When it is forgotten (navd's clock, s).
    expires: f64,
}

/// Every source's current obstacles.
#[derive(Debug, Default)]
pub struct Board {
    sources: HashMap<SourceId, Vec<Reported>>,
}

impl Board {
    /// `source`'s list is now `update`, received at `now`; an obstacle
    /// without a time to live lasts `default_ttl` seconds.
    pub fn put(&mut self, source: SourceId, update: &ObstacleUpdate, now: f64, default_ttl: f64) {
        let list = update
            .obstacles
            .iter()
            .map(|o| Reported {
                obstacle: Obstacle {
                    label: obstacle_name(&source, &o.id),
                    shape: o.shape,
                    velocity: o.velocity,
                },
                received: now,
                expires: now + o.ttl.unwrap_or(default_ttl),
            })
            .collect::<Vec<_>>();
        if list.is_empty() {
            self.sources.remove(&source);
        } else {
            self.sources.insert(source, list);
        }
    }

    /// Forget `source` (its token went); whether it had any obstacle.
    pub fn forget(&mut self, source: &SourceId) -> bool {
        self.sources.remove(source).is_some()
    }

    /// Drop what expired by `now`; whether anything did.
    pub fn expire(&mut self, now: f64) -> bool {
        let before = self.len();
        for list in self.sources.values_mut() {
            list.retain(|r| r.expires > now);
        }
        self.sources.retain(|_, list| !list.is_empty());
        self.len() != before
    }

    /// When the next obstacle expires, or, while one moves, when its swept
    /// region must be moved on (half the horizon from `now`).
    pub fn next_change(&self, now: f64, horizon: f64) -> Option<f64> {
        let reported = || self.sources.values().flatten();
        let expiry = reported().map(|r| r.expires).fold(f64::INFINITY, f64::min);
        let moving = reported().any(|r| r.obstacle.velocity != [0.0; 2]);
        let sweep = if moving {
            now + 0.5 * horizon
        } else {
            f64::INFINITY
        };
        let t = expiry.min(sweep);
        t.is_finite().then_some(t)
    }

    /// How many obstacles there are.
    pub fn len(&self) -> usize {
        self.sources.values().map(Vec::len).sum()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    /// The obstacles at `now`, each moved on along its velocity since it
    /// was received, in a deterministic order (by label).
    pub fn at(&self, now: f64) -> Vec<Obstacle> {
        let mut out: Vec<Obstacle> = self
            .sources
            .values()
            .flatten()
            .map(|r| {
                let dt = (now - r.received).max(0.0);
                let v = r.obstacle.velocity;
                let moved = |c: [f64; 2]| [c[0] + v[0] * dt, c[1] + v[1] * dt];
                let shape = match r.obstacle.shape {
                    ObstacleShape::Circle { center, radius } => ObstacleShape::Circle {
                        center: moved(center),
                        radius,
                    },
                    ObstacleShape::Box { center, half_extents } => ObstacleShape::Box {
                        center: moved(center),
                        half_extents,
                    },
                };
                Obstacle {
                    shape,
                    ..r.obstacle.clone()
                }
            })
            .collect();
        out.sort_by(|a, b| a.label.cmp(&b.label));
        out
    }
}

/// What planning avoids: the obstacles, swept over the horizon, and the
/// nodes of one library they block. A route's trees are repaired for
/// exactly its overlay.
#[derive(Debug, Default)]
pub struct Overlay {
    /// The swept obstacles.
    pub obstacles: Obstacles,
    /// The nodes they block.
    pub blocked: Blocked,
}

impl Overlay {
    /// `obstacles` on `library`.
    pub fn new(obstacles: Obstacles, library: &Library) -> Overlay {
        let blocked = obstacles.blocked(library);
        Overlay { obstacles, blocked }
    }

    /// No obstacles.
    pub fn none() -> Arc<Overlay> {
        static NONE: OnceLock<Arc<Overlay>> = OnceLock::new();
        NONE.get_or_init(|| Arc::new(Overlay::default())).clone()
    }

    /// Its generation ([`Obstacles::generation`]).
    pub fn generation(&self) -> u64 {
        self.obstacles.generation()
    }

    /// The labels of the obstacles blocking any of `nodes`, at most
    /// [`MAX_LISTED_OBSTACLES`], as events name them.
    pub fn naming(&self, nodes: &[u32]) -> Vec<String> {
        self.blocked
            .blocking(nodes)
            .into_iter()
            .take(MAX_LISTED_OBSTACLES)
            .map(|k| self.obstacles.label(k).to_owned())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn update(json: &str) -> ObstacleUpdate {
        gracenav_proto::decode(json.as_bytes()).unwrap()
    }

    #[test]
    fn a_source_replaces_its_list_and_obstacles_expire_and_move_on() {
        let mut board = Board::default();
        let lidar = SourceId::new("lidar").unwrap();
        board.put(
            lidar.clone(),
            &update(
                r#"{"schema":2,"obstacles":[
                {"id":"person","shape":{"circle":{"center":[1.0,1.0],"radius":0.3}},"velocity":[0.5,0.0],"ttl":1.0},
                {"id":"cart","shape":{"box":{"center":[2.0,1.0],"half_extents":[0.4,0.2]}}}]}"#,
            ),
            10.0,
            2.0,
        );
        assert_eq!(board.len(), 2);
        let at = board.at(10.5);
        assert_eq!(at[0].label, "lidar/cart");
        assert_eq!(
            at[1].shape,
            ObstacleShape::Circle {
                center: [1.25, 1.0],
                radius: 0.3
            },
            "moved on for half a second"
        );
        assert_eq!(
            board.next_change(10.5, 2.0),
            Some(11.0),
            "the person expires, or moves on"
        );
        assert!(!board.expire(10.9));
        assert!(board.expire(11.0));
        assert_eq!(board.len(), 1, "the cart lasts the default 2 s");
        assert!(board.expire(12.0));
        assert!(board.is_empty());
        board.put(lidar.clone(), &update(r#"{"schema":2,"obstacles":[{"id":"a","shape":{"circle":{"center":[1.0,1.0],"radius":0.3}}}]}"#), 13.0, 2.0);
        board.put(
            lidar.clone(),
            &update(r#"{"schema":2,"obstacles":[]}"#),
            13.1,
            2.0,
        );
        assert!(board.is_empty(), "an empty list clears the source");
        board.put(lidar.clone(), &update(r#"{"schema":2,"obstacles":[{"id":"a","shape":{"circle":{"center":[1.0,1.0],"radius":0.3}}}]}"#), 14.0, 2.0);
        assert!(board.forget(&lidar));
        assert!(board.is_empty());
    }
}
