//! The obstacles sources report on `{p}/obstacles/{source}`, as navd keeps
//! them: each source's last list, every obstacle until its time to live
//! passes or its source's liveliness token goes ([`Board`]), from which the
//! planner makes the [`Overlay`](crate::obstacle::Overlay) every route
//! carries.

use std::collections::HashMap;

use gracenav_proto::{obstacle_name, ObstacleShape, ObstacleUpdate, SourceId};

use crate::obstacle::Obstacle;

/// One obstacle as received.
#[derive(Debug, Clone)]
struct Reported {
    obstacle: Obstacle,
    /// When navd received it (navd's clock, s).
    received: f64,
    /// When it is forgotten (navd's clock, s).
    expires: f64,
}

/// The most sources whose obstacles navd keeps at once: a hostile or
/// broken network inventing source ids cannot grow the board without bound.
pub const MAX_SOURCES: usize = 256;

/// The most obstacles navd keeps at once, of all sources: bounds the
/// board's memory and the cost of planning around it.
pub const MAX_KEPT: usize = 4096;

/// Every source's current obstacles.
#[derive(Debug, Default)]
pub struct Board {
    sources: HashMap<SourceId, Vec<Reported>>,
    /// When the obstacles were last moved on for planning ([`Board::at`],
    /// [`Board::moving_on`]), navd's clock (s).
    moved_at: Option<f64>,
}

impl Board {
    /// `source`'s list is now `update`, received at `now`, on a map whose
    /// corners are `bounds`; an obstacle without a time to live lasts
    /// `default_ttl` seconds. Whether what is planned around changed: a
    /// source re-sending the same obstacles at rest only extends their
    /// lives, and nothing needs planning again.
    ///
    /// An update that is valid on the wire but absurd here is refused
    /// whole, with the reason, and changes nothing: an obstacle larger
    /// across than the map (no sensor sees one; static features belong in
    /// the map, and planning around it would block every policy), a source
    /// beyond [`MAX_SOURCES`], or obstacles beyond [`MAX_KEPT`] in all.
    pub fn put(
        &mut self,
        source: SourceId,
        update: &ObstacleUpdate,
        now: f64,
        default_ttl: f64,
        bounds: [[f64; 2]; 2],
    ) -> Result<bool, String> {
        let size = [0, 1].map(|k| bounds[1][k] - bounds[0][k]);
        let largest = size[0].max(size[1]);
        for (i, o) in update.obstacles.iter().enumerate() {
            let across = match o.shape {
                ObstacleShape::Circle { radius, .. } => 2.0 * radius,
                ObstacleShape::Box { half_extents, .. } => 2.0 * half_extents[0].max(half_extents[1]),
            };
            if across > largest {
                return Err(format!(
                    "obstacles[{i}] ({}) is {across} m across, larger than the map ({} × {} m): report obstacles as large as they are, and put static features in the map",
                    o.id, size[0], size[1]
                ));
            }
        }
        let held = self.sources.get(&source).map_or(0, Vec::len);
        if held == 0 && !update.obstacles.is_empty() && self.sources.len() >= MAX_SOURCES {
            return Err(format!(
                "navd keeps the obstacles of at most {MAX_SOURCES} sources at once: merge sources, or let some go (their liveliness tokens, or empty lists)"
            ));
        }
        if self.len() - held + update.obstacles.len() > MAX_KEPT {
            return Err(format!(
                "navd keeps at most {MAX_KEPT} obstacles of all sources at once, and {} are kept besides this source's: report fewer, larger obstacles",
                self.len() - held
            ));
        }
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
        let same = |old: &Vec<Reported>| {
            old.len() == list.len()
                && old.iter().zip(&list).all(|(a, b)| {
                    a.obstacle.label == b.obstacle.label
                        && a.obstacle.shape == b.obstacle.shape
                        && a.obstacle.velocity == [0.0; 2]
                        && b.obstacle.velocity == [0.0; 2]
                })
        };
        let changed = !self.sources.get(&source).map_or(list.is_empty(), same);
        if list.is_empty() {
            self.sources.remove(&source);
        } else {
            self.sources.insert(source, list);
        }
        Ok(changed)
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
    /// region must be moved on: half the horizon after it last was (from
    /// `now` if it never was).
    pub fn next_change(&self, now: f64, horizon: f64) -> Option<f64> {
        let reported = || self.sources.values().flatten();
        let expiry = reported().map(|r| r.expires).fold(f64::INFINITY, f64::min);
        let moving = reported().any(|r| r.obstacle.velocity != [0.0; 2]);
        let sweep = if moving {
            self.moved_at.unwrap_or(now) + 0.5 * horizon
        } else {
            f64::INFINITY
        };
        let t = expiry.min(sweep);
        t.is_finite().then_some(t)
    }

    /// The obstacles are being moved on at `now`: a planning run that will
    /// call [`Board::at`] has been asked for, so no other change is due
    /// from their motion until half a horizon later.
    pub fn moving_on(&mut self, now: f64) {
        self.moved_at = Some(now);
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
    pub fn at(&mut self, now: f64) -> Vec<Obstacle> {
        self.moved_at = Some(now);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The lab's corners.
    const LAB: [[f64; 2]; 2] = [[0.0, 0.0], [4.0, 4.0]];

    fn update(json: &str) -> ObstacleUpdate {
        gracenav_proto::decode(json.as_bytes()).unwrap()
    }

    /// An update of one disc `id` at `x`, with `extra` fields.
    fn disc(id: &str, x: f64, extra: &str) -> ObstacleUpdate {
        update(&format!(
            r#"{{"schema":2,"obstacles":[{{"id":"{id}","shape":{{"circle":{{"center":[{x},1.0],"radius":0.3}}}}{extra}}}]}}"#
        ))
    }

    #[test]
    fn a_source_replaces_its_list_and_obstacles_expire_and_move_on() {
        let mut board = Board::default();
        let lidar = SourceId::new("lidar").unwrap();
        let two = update(
            r#"{"schema":2,"obstacles":[
                {"id":"person","shape":{"circle":{"center":[1.0,1.0],"radius":0.3}},"velocity":[0.5,0.0],"ttl":1.0},
                {"id":"cart","shape":{"box":{"center":[2.0,1.0],"half_extents":[0.4,0.2]}}}]}"#,
        );
        assert_eq!(board.put(lidar.clone(), &two, 10.0, 2.0, LAB), Ok(true));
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
        let empty = update(r#"{"schema":2,"obstacles":[]}"#);
        assert_eq!(
            board.put(lidar.clone(), &disc("a", 1.0, ""), 13.0, 2.0, LAB),
            Ok(true)
        );
        assert_eq!(board.put(lidar.clone(), &empty, 13.1, 2.0, LAB), Ok(true));
        assert!(board.is_empty(), "an empty list clears the source");
        assert_eq!(
            board.put(lidar.clone(), &empty, 13.2, 2.0, LAB),
            Ok(false),
            "clearing nothing changes nothing"
        );
        board
            .put(lidar.clone(), &disc("a", 1.0, ""), 14.0, 2.0, LAB)
            .unwrap();
        assert!(board.forget(&lidar));
        assert!(board.is_empty());
    }

    #[test]
    fn a_moving_obstacle_is_moved_on_every_half_horizon_until_it_expires() {
        let mut board = Board::default();
        let cam = SourceId::new("cam").unwrap();
        board
            .put(
                cam,
                &disc("p", 1.0, r#","velocity":[0.3,0.0],"ttl":10.0"#),
                0.0,
                2.0,
                LAB,
            )
            .unwrap();
        board.at(0.0);
        assert_eq!(
            board.next_change(0.4, 2.0),
            Some(1.0),
            "half the 2 s horizon after the last sweep"
        );
        assert_eq!(
            board.next_change(1.2, 2.0),
            Some(1.0),
            "still due when the clock has passed it"
        );
        board.moving_on(1.2);
        assert_eq!(board.next_change(1.3, 2.0), Some(2.2));
        board.at(2.2);
        assert_eq!(board.next_change(9.5, 2.0), Some(3.2));
        board.at(9.5);
        assert_eq!(board.next_change(9.5, 2.0), Some(10.0), "then it expires");
    }

    #[test]
    fn re_sent_obstacles_at_rest_need_no_planning_but_live_on() {
        let mut board = Board::default();
        let cam = SourceId::new("cam").unwrap();
        assert_eq!(
            board.put(cam.clone(), &disc("a", 1.0, ""), 0.0, 2.0, LAB),
            Ok(true)
        );
        assert_eq!(
            board.put(cam.clone(), &disc("a", 1.0, ""), 1.5, 2.0, LAB),
            Ok(false)
        );
        assert!(!board.expire(2.5), "re-sent at 1.5 s, it lasts to 3.5 s");
        assert_eq!(
            board.put(cam.clone(), &disc("a", 1.1, ""), 3.0, 2.0, LAB),
            Ok(true),
            "moved"
        );
        assert_eq!(
            board.put(cam.clone(), &disc("b", 1.1, ""), 3.1, 2.0, LAB),
            Ok(true),
            "another"
        );
        let walking = r#","velocity":[0.3,0.0]"#;
        assert_eq!(
            board.put(cam.clone(), &disc("b", 1.1, walking), 3.2, 2.0, LAB),
            Ok(true)
        );
        assert_eq!(
            board.put(cam.clone(), &disc("b", 1.1, walking), 3.3, 2.0, LAB),
            Ok(true),
            "a moving obstacle seen again where it was seen before has not moved on as predicted"
        );
    }

    #[test]
    fn absurd_updates_are_refused_whole_and_change_nothing() {
        let mut board = Board::default();
        let cam = SourceId::new("cam").unwrap();
        board
            .put(cam.clone(), &disc("a", 1.0, ""), 0.0, 2.0, LAB)
            .unwrap();
        let huge = update(
            r#"{"schema":2,"obstacles":[{"id":"ok","shape":{"circle":{"center":[1.0,1.0],"radius":0.3}}},
            {"id":"hall","shape":{"box":{"center":[2.0,2.0],"half_extents":[2.5,0.1]}}}]}"#,
        );
        let why = board.put(cam.clone(), &huge, 0.1, 2.0, LAB).unwrap_err();
        assert!(
            why.contains("obstacles[1] (hall) is 5 m across, larger than the map (4 × 4 m)"),
            "{why}"
        );
        assert_eq!(board.at(0.1)[0].label, "cam/a", "the last good list stays");

        for k in 1..MAX_SOURCES {
            let source = SourceId::new(format!("s{k}")).unwrap();
            board.put(source, &disc("a", 1.0, ""), 0.2, 2.0, LAB).unwrap();
        }
        let one_more = SourceId::new("late").unwrap();
        let why = board
            .put(one_more.clone(), &disc("a", 1.0, ""), 0.3, 2.0, LAB)
            .unwrap_err();
        assert!(why.contains("at most 256 sources"), "{why}");
        let empty = update(r#"{"schema":2,"obstacles":[]}"#);
        assert_eq!(
            board.put(one_more, &empty, 0.3, 2.0, LAB),
            Ok(false),
            "an empty list is no new source"
        );
        assert_eq!(board.len(), MAX_SOURCES);
    }

    #[test]
    fn the_board_keeps_at_most_max_kept_obstacles() {
        let mut board = Board::default();
        let many = |n: usize| ObstacleUpdate {
            obstacles: (0..n)
                .map(|i| gracenav_proto::Obstacle {
                    id: gracenav_proto::ObstacleId::new(format!("o{i}")).unwrap(),
                    shape: ObstacleShape::Circle {
                        center: [1.0, 1.0],
                        radius: 0.1,
                    },
                    velocity: [0.0; 2],
                    ttl: None,
                })
                .collect(),
        };
        let per = MAX_KEPT / 16;
        for k in 0..16 {
            let source = SourceId::new(format!("s{k}")).unwrap();
            board.put(source, &many(per), 0.0, 2.0, LAB).unwrap();
        }
        assert_eq!(board.len(), MAX_KEPT);
        let why = board
            .put(SourceId::new("s16").unwrap(), &many(1), 0.0, 2.0, LAB)
            .unwrap_err();
        assert!(why.contains("at most 4096 obstacles"), "{why}");
        board
            .put(SourceId::new("s0").unwrap(), &many(per), 0.1, 2.0, LAB)
            .expect("a source replacing its own list is not counted twice");
    }
}
