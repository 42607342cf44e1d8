//! A task's way through its goals: one single-goal tree per goal, the order
//! and loop count in which a patrol visits them, and, after a patrol's last
//! goal, the tree that brings the robot to rest.
//!
//! Every tree of a route is built when the task is accepted, so the tree of
//! the next goal is always ready before the last policy to the current one
//! ends (DESIGN §5). A route is refused at once when one of its goals cannot
//! be passed on the way to the next without stopping.

use std::borrow::Cow;
use std::sync::Arc;

use gracenav_proto::{ErrorCode, Loops, ProtoError};

use crate::connector::Connectors;
use crate::graph::Graph;
use crate::map::Map;
use crate::obstacle::{Overlay, World};
use crate::tree::Tree;

/// Where along its route a task is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Leg {
    /// The goal being approached (for the rest leg: the last goal's).
    pub goal_index: u32,
    /// The patrol loop, from 0.
    pub loop_index: u32,
    /// Coming to rest after a patrol's last goal.
    pub resting: bool,
}

/// The trees of a task, repaired for the obstacles of its overlay.
#[derive(Debug, Clone)]
pub struct Route {
    goals: Vec<Arc<Tree>>,
    loops: Loops,
    rest: Option<Arc<Tree>>,
    patrol: bool,
    overlay: Arc<Overlay>,
}

impl Route {
    /// A point goal: one tree, reached once.
    pub fn point(tree: Arc<Tree>) -> Route {
        Route {
            goals: vec![tree],
            loops: Loops::Count(1),
            rest: None,
            patrol: false,
            overlay: Overlay::none(),
        }
    }

    /// A patrol through the goals of `goals` in order, `loops` times, then to
    /// rest along `rest`. Each goal node must lead to the next goal (and the
    /// last to the first when looping, and to rest when not forever).
    pub fn patrol(goals: Vec<Arc<Tree>>, loops: Loops, rest: Option<Arc<Tree>>) -> Result<Route, ProtoError> {
        let route = Route {
            goals,
            loops,
            rest,
            patrol: true,
            overlay: Overlay::none(),
        };
        let mut leg = Leg::default();
        // One pass through every hand-over the route can make (a second loop
        // repeats the first), checking that the next tree knows the way on.
        for _ in 0..=route.goals.len() {
            let Some(next) = route.after(leg) else { break };
            let from = route.tree(leg).goal;
            if route.tree(next).cost_to_go(from).is_none() {
                return Err(ProtoError::new(
                    ErrorCode::Unreachable,
                    format!(
                        "{} cannot be reached from goal {} without stopping",
                        route.name(next),
                        leg.goal_index
                    ),
                ));
            }
            leg = next;
        }
        Ok(route)
    }

    fn name(&self, leg: Leg) -> String {
        if leg.resting {
            "a rest after the last goal".into()
        } else {
            format!("goal {}", leg.goal_index)
        }
    }

    /// The tree that leads along `leg`.
    pub fn tree(&self, leg: Leg) -> &Arc<Tree> {
        match (&self.rest, leg.resting) {
            (Some(rest), true) => rest,
            _ => &self.goals[leg.goal_index as usize % self.goals.len()],
        }
    }

    /// The leg after `leg`, or `None` when reaching `leg`'s goal ends the task.
    pub fn after(&self, leg: Leg) -> Option<Leg> {
        if leg.resting {
            return None;
        }
        let last_goal = leg.goal_index as usize + 1 >= self.goals.len();
        if !last_goal {
            return Some(Leg {
                goal_index: leg.goal_index + 1,
                ..leg
            });
        }
        let another_loop = match self.loops {
            Loops::Forever => true,
            Loops::Count(n) => leg.loop_index + 1 < n,
        };
        if another_loop {
            return Some(Leg {
                goal_index: 0,
                loop_index: leg.loop_index + 1,
                resting: false,
            });
        }
        self.rest.as_ref().map(|_| Leg { resting: true, ..leg })
    }

    /// The obstacles its trees avoid.
    pub fn overlay(&self) -> &Arc<Overlay> {
        &self.overlay
    }

    /// The same route on `overlay`, its trees repaired for it on `graph`,
    /// each distinct tree once.
    ///
    /// A tree's arrival (the approach connector past its goal node to a
    /// goal point no hold holds, [`Tree::arrival`]) is no library node, so
    /// the overlay does not block it: its D' is checked here against the
    /// obstacles and `map` by `connectors`, and while it meets them the goal
    /// node counts as blocked, so that the tree leads nowhere and the robot
    /// is brought to rest short of them rather than onto them.
    pub fn repaired(
        &self,
        graph: &Graph,
        connectors: &Connectors,
        map: &Map,
        overlay: Arc<Overlay>,
    ) -> Route {
        let changed = overlay.blocked.changes_from(&self.overlay.blocked);
        let world = World {
            map,
            obstacles: &overlay.obstacles,
        };
        let mut done: Vec<(*const Tree, Arc<Tree>)> = Vec::new();
        let mut repair = |tree: &Arc<Tree>| {
            if let Some((_, t)) = done.iter().find(|(p, _)| *p == Arc::as_ptr(tree)) {
                return t.clone();
            }
            let goal = tree.goal;
            let now = tree
                .arrival()
                .is_some_and(|a| connectors.clear_of(&world, a).is_err());
            // Blocked on the arrival's account when this tree was repaired:
            // its goal unreachable though no obstacle blocked the node.
            let before = tree.arrival().is_some()
                && tree.cost_to_go(goal).is_none()
                && !self.overlay.blocked.contains(goal);
            let with_goal = now.then(|| overlay.blocked.with(goal));
            let blocked = with_goal.as_ref().unwrap_or(&overlay.blocked);
            let mut changed = Cow::Borrowed(changed.as_slice());
            if let (true, Err(at)) = (now != before, changed.binary_search(&goal)) {
                changed.to_mut().insert(at, goal);
            }
            let t = Arc::new(tree.repaired(graph, blocked, &changed));
            done.push((Arc::as_ptr(tree), t.clone()));
            t
        };
        Route {
            goals: self.goals.iter().map(&mut repair).collect(),
            rest: self.rest.as_ref().map(&mut repair),
            overlay: overlay.clone(),
            ..self.clone()
        }
    }

    /// Whether reaching `leg`'s goal completes a patrol loop.
    pub fn ends_loop(&self, leg: Leg) -> bool {
        self.patrol && !leg.resting && leg.goal_index as usize + 1 == self.goals.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::tests::lab_library;
    use crate::tree::tests::lab_tree;
    use crate::tree::Criterion;

    fn tree() -> Arc<Tree> {
        Arc::new(lab_tree().1.clone())
    }

    fn legs(route: &Route) -> Vec<(u32, u32, bool)> {
        let mut leg = Leg::default();
        let mut out = vec![(0, 0, false)];
        while let Some(next) = route.after(leg) {
            out.push((next.goal_index, next.loop_index, next.resting));
            leg = next;
            if out.len() > 20 {
                break;
            }
        }
        out
    }

    #[test]
    fn a_point_goal_is_one_leg() {
        assert_eq!(legs(&Route::point(tree())), vec![(0, 0, false)]);
    }

    #[test]
    fn a_patrol_visits_its_goals_in_order_each_loop_then_rests() {
        let route = Route::patrol(vec![tree(), tree()], Loops::Count(2), Some(tree())).unwrap();
        assert_eq!(
            legs(&route),
            vec![
                (0, 0, false),
                (1, 0, false),
                (0, 1, false),
                (1, 1, false),
                (1, 1, true)
            ]
        );
        assert!(route.ends_loop(Leg {
            goal_index: 1,
            loop_index: 0,
            resting: false
        }));
        assert!(!route.ends_loop(Leg::default()));
    }

    #[test]
    fn a_patrol_forever_never_ends() {
        let route = Route::patrol(vec![tree(), tree(), tree()], Loops::Forever, None).unwrap();
        assert_eq!(legs(&route).len(), 21);
    }

    #[test]
    fn an_obstacle_on_the_arrival_blocks_the_goal_until_it_goes() {
        use crate::connector::tests::lab_connectors;
        use crate::library::tests::lab_map;
        use crate::obstacle::{Obstacle, Obstacles};

        use crate::tree::Goal;
        use gracenav_proto::ObstacleShape;
        let (lib, map, connectors) = (lab_library(), lab_map(), lab_connectors());
        let graph = &lab_tree().0;
        // A goal no hold holds: the tree ends with an approach.
        let tree = connectors
            .destination(lib, graph, map, &Goal::Point([1.2, 2.8]), Criterion::Fastest)
            .unwrap();
        let arrival = tree.arrival().expect("an approach").clone();
        let tree = Arc::new(tree);
        let overlay = |obstacles: &[Obstacle], generation| {
            Arc::new(Overlay::new(Obstacles::new(obstacles, 2.0, generation), lib))
        };
        // A person beyond the approach's end, where its D' (grown by the
        // robot's radius) reaches and the goal node's does not: the overlay
        // alone would leave the goal open.
        let (start, end) = (arrival.start_state(), arrival.end_state());
        let away = [end[0] - start[0], end[1] - start[1]];
        let length = away[0].hypot(away[1]);
        let person = (0..60)
            .map(|k| {
                let u = 0.01 * k as f64 / length;
                Obstacle {
                    label: "cam/person".into(),
                    shape: ObstacleShape::Circle {
                        center: [end[0] + u * away[0], end[1] + u * away[1]],
                        radius: 0.05,
                    },
                    velocity: [0.0; 2],
                }
            })
            .find(|p| {
                let alone = overlay(std::slice::from_ref(p), 1);
                let world = World {
                    map,
                    obstacles: &alone.obstacles,
                };
                !alone.blocked.contains(tree.goal) && connectors.clear_of(&world, &arrival).is_err()
            })
            .expect("a place the approach's D' reaches and the goal node's does not");
        let route = Route::point(tree.clone());
        let blocked = route.repaired(graph, connectors, map, overlay(&[person], 1));
        let leg = Leg::default();
        assert_eq!(
            blocked.tree(leg).cost_to_go(tree.goal),
            None,
            "the goal leads nowhere while its arrival is blocked"
        );
        let clear = blocked.repaired(graph, connectors, map, overlay(&[], 2));
        assert!(
            clear.tree(leg).costs().eq(tree.costs()),
            "the person gone, every cost is back"
        );
    }

    #[test]
    fn a_goal_that_does_not_lead_on_is_refused() {
        // A node that nothing leads to from the (2, 2) hold: a full-size
        // policy keeps to its lattice coset, but the narrow scales join
        // the cosets at rest, so search for one (a cruise near a wall).
        let (graph, first) = lab_tree();
        let lib = lab_library();
        let elsewhere = (0..lib.len() as u32)
            .step_by(97)
            .map(|id| Tree::build(lib, graph, id, Criterion::Fastest))
            .find(|t| t.reachable() > 1 && t.cost_to_go(first.goal).is_none())
            .expect("a node with a tree that the (2, 2) hold is not in");
        let elsewhere = Arc::new(elsewhere);
        let err = Route::patrol(vec![tree(), elsewhere], Loops::Count(1), None).unwrap_err();
        assert_eq!(err.code, ErrorCode::Unreachable, "{}", err.message);
        assert!(err.message.contains("goal 1"), "{}", err.message);
    }
}
