//! `navd walk`: an obstacle source for trying dynamic obstacles without a
//! tracker. A person (a circle) walks back and forth along waypoints at a
//! steady speed; ten times a second the source puts its position and
//! velocity on `{p}/obstacles/{source}` with a short time to live, under a
//! liveliness token on the same key, so navd forgets the person at once when
//! the walk ends (SIGINT, SIGTERM) and within the ttl if it is killed.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gracenav_link::ZenohArgs;
use gracenav_proto::{encode, Keys, Obstacle, ObstacleId, ObstacleShape, ObstacleUpdate, SourceId};

use super::serve::{init_logging, runtime, shutdown_signal};

/// How often the position is put.
pub(crate) const PERIOD: Duration = Duration::from_millis(100);
/// How long each put lasts at navd: a few periods, so a lost sample or two
/// does not make the person vanish, and a killed source's person goes soon.
const TTL: f64 = 0.5;

/// Arguments of `navd walk`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Waypoints `x,y` (m, map frame), at least two: the person walks from
    /// the first to the last and back, again and again.
    #[arg(long = "via", value_name = "X,Y", required = true, num_args = 1.., value_parser = parse_point)]
    via: Vec<[f64; 2]>,
    /// Walking speed (m/s).
    #[arg(long, default_value_t = 0.5)]
    speed: f64,
    /// The person's radius (m).
    #[arg(long, default_value_t = 0.3)]
    radius: f64,
    /// The source id (the key's `{source}`).
    #[arg(long, default_value = "walk")]
    source: String,
    /// The obstacle's id; events name it `{source}/{id}`.
    #[arg(long, default_value = "person")]
    id: String,
    /// Key prefix of the deployment.
    #[arg(long, default_value = gracenav_proto::keys::DEFAULT_PREFIX)]
    prefix: String,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn parse_point(s: &str) -> Result<[f64; 2], String> {
    let parts: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|e| format!("{s:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match parts[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y]),
        _ => Err(format!("{s:?}: give a point as x,y in metres, e.g. 1.5,2.0")),
    }
}

/// Where a walker going back and forth along `via` at `speed` is `t`
/// seconds after leaving the first point, and its velocity.
pub fn walker_at(via: &[[f64; 2]], speed: f64, t: f64) -> ([f64; 2], [f64; 2]) {
    let legs: Vec<([f64; 2], [f64; 2], f64)> = via
        .windows(2)
        .map(|w| (w[0], w[1], (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])))
        .collect();
    // There and back: the legs forward, then reversed.
    let back: Vec<([f64; 2], [f64; 2], f64)> = legs.iter().rev().map(|&(a, b, l)| (b, a, l)).collect();
    let round: Vec<_> = legs.into_iter().chain(back).filter(|l| l.2 > 0.0).collect();
    let total: f64 = round.iter().map(|l| l.2).sum();
    if total <= 0.0 || speed <= 0.0 {
        return (via[0], [0.0; 2]);
    }
    let mut s = (t * speed).rem_euclid(total);
    for (a, b, l) in round {
        if s <= l {
            let u = [(b[0] - a[0]) / l, (b[1] - a[1]) / l];
            return ([a[0] + u[0] * s, a[1] + u[1] * s], [u[0] * speed, u[1] * speed]);
        }
        s -= l;
    }
    (via[0], [0.0; 2])
}

/// The update a walker along `via` at `speed`, of `radius`, puts `t`
/// seconds after leaving the first point: one circle, with its velocity
/// and a ttl of a few periods.
pub fn walker_update(id: &ObstacleId, via: &[[f64; 2]], speed: f64, radius: f64, t: f64) -> ObstacleUpdate {
    let (center, velocity) = walker_at(via, speed, t);
    ObstacleUpdate {
        obstacles: vec![Obstacle {
            id: id.clone(),
            shape: ObstacleShape::Circle { center, radius },
            velocity,
            ttl: Some(TTL),
        }],
    }
}

/// Run `navd walk` until SIGINT or SIGTERM.
pub fn run(args: Args) -> anyhow::Result<()> {
    init_logging();
    if args.via.len() < 2 {
        bail!("--via: give at least two waypoints");
    }
    if !(args.speed > 0.0 && args.speed <= gracenav_proto::MAX_OBSTACLE_SPEED) {
        bail!("--speed: in (0, {}] m/s", gracenav_proto::MAX_OBSTACLE_SPEED);
    }
    let keys = Keys::new(&args.prefix).with_context(|| format!("--prefix {:?}", args.prefix))?;
    let source = SourceId::new(&args.source).context("--source")?;
    let id = ObstacleId::new(&args.id).context("--id")?;
    let key = keys.obstacles(&source);
    let update = |t: f64| walker_update(&id, &args.via, args.speed, args.radius, t);
    // Refuse a bad radius here, with the protocol's own message.
    gracenav_proto::decode::<ObstacleUpdate>(&encode(&update(0.0))?)
        .map_err(|e| anyhow::anyhow!("{}", e.message))?;
    runtime()?.block_on(async {
        let session = args.zenoh.open_participant().await?;
        let token = session
            .liveliness()
            .declare_token(&key)
            .await
            .map_err(|e| anyhow::anyhow!(e))?;
        tracing::info!(%key, via = ?args.via, speed = args.speed, "walking");
        let started = Instant::now();
        let mut tick = tokio::time::interval(PERIOD);
        let shutdown = shutdown_signal();
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                () = &mut shutdown => break,
                _ = tick.tick() => {
                    let payload = encode(&update(started.elapsed().as_secs_f64()))?;
                    session.put(&key, payload).await.map_err(|e| anyhow::anyhow!(e))?;
                }
            }
        }
        drop(token);
        session.close().await.map_err(|e| anyhow::anyhow!(e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_walker_goes_there_and_back_at_its_speed() {
        let via = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]];
        let (p, v) = walker_at(&via, 0.5, 1.0);
        assert_eq!((p, v), ([0.5, 0.0], [0.5, 0.0]));
        let (p, v) = walker_at(&via, 0.5, 5.0);
        assert_eq!((p, v), ([2.0, 0.5], [0.0, 0.5]));
        // 3 m out, 3 m back: at 7 s (3.5 m) half a metre on the way back.
        let (p, v) = walker_at(&via, 0.5, 7.0);
        assert_eq!((p, v), ([2.0, 0.5], [0.0, -0.5]));
        let (p, _) = walker_at(&via, 0.5, 12.0);
        assert_eq!(p, [0.0, 0.0], "a round trip takes 12 s");
    }
}
