//! Map puts: the new map's library and graph built on the blocking pool,
//! then swapped in for every task at once.

use std::sync::Arc;

use gracenav_proto::{ErrorCode, MapFile, MapVersion, ProtoError};
use zenoh::query::Query;

use crate::obstacle::Overlay;

use super::super::state::Planner;
use super::{Input, Kind, Service};

impl Service {
    /// Decode a map put here; build its library and graph on the blocking
    /// pool and come back as [`Input::MapBuilt`].
    pub(super) async fn map_put(&self, query: Query) {
        let file = match self.decode::<MapFile>(Kind::MapPut, &query) {
            Ok(file) => file,
            Err(e) => return self.reply::<MapVersion>(Kind::MapPut, &query, Err(e)).await,
        };
        let planner = self.shared.planner();
        let tx = self.tx.clone();
        tokio::spawn(async move {
            let built = tokio::task::spawn_blocking(move || {
                let built = planner.with_map(file).map(Box::new);
                let same = built
                    .as_ref()
                    .is_ok_and(|b| b.map.geometry() == planner.map.geometry());
                (built, same)
            })
            .await
            .unwrap_or_else(|e| {
                let e = ProtoError::new(ErrorCode::Internal, format!("building the library failed: {e}"));
                (Err(e), false)
            });
            let _ = tx
                .send(Input::MapBuilt {
                    query,
                    planner: built.0,
                    same_geometry: built.1,
                })
                .await;
        });
    }

    /// Plan on `planner` from now on. Every task still to run is planned
    /// again on it: robots follow their self-contained switches meanwhile,
    /// then are re-captured from wherever they are, or balance. A map of the
    /// same geometry (a comment, a name) places the same library, node for
    /// node: routes, trees and obstacles stay, and no task notices.
    pub(super) async fn swap(&self, query: Query, planner: Planner, same_geometry: bool) {
        let version = MapVersion {
            name: planner.file.name.clone(),
            version: planner.map.version().to_owned(),
        };
        tracing::info!(map = %version.name, version = version.version, policies = planner.library.len(), same_geometry, "map replaced");
        self.shared.act(|core| {
            core.planner = Arc::new(planner);
            if same_geometry {
                return ((), Vec::new());
            }
            // Blocked nodes are the old library's: planned again below.
            core.overlay = Overlay::none();
            ((), core.hub.map_changed(self.shared.now()))
        });
        // Results still in flight on the old planner are dropped when they
        // come back: these bring them again.
        self.rebuild_restored();
        self.replan_obstacles();
        self.reply(Kind::MapPut, &query, Ok(version)).await;
    }
}
