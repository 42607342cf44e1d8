//! What simbot's "sensors" make of the true state: optional Gaussian noise on
//! the position state it publishes, from a seeded generator so a noisy run
//! can be repeated.

use crate::sim::PositionState;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Standard deviations of the measurement noise.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Noise {
    /// On x and y (m).
    pub pos: f64,
    /// On ẋ and ẏ (m/s).
    pub vel: f64,
    /// Seed of the generator.
    pub seed: u64,
}

/// Measures position states with [`Noise`].
#[derive(Debug, Clone)]
pub struct Sensor {
    pos: Normal<f64>,
    vel: Normal<f64>,
    rng: ChaCha8Rng,
}

impl Sensor {
    /// A sensor with `noise`; fails on a negative or non-finite deviation.
    pub fn new(noise: Noise) -> anyhow::Result<Sensor> {
        let normal = |sd: f64, what: &str| {
            anyhow::ensure!(sd.is_finite() && sd >= 0.0, "{what} noise must be ≥ 0, got {sd}");
            Ok(Normal::new(0.0, sd)?)
        };
        Ok(Sensor {
            pos: normal(noise.pos, "position")?,
            vel: normal(noise.vel, "velocity")?,
            rng: ChaCha8Rng::seed_from_u64(noise.seed),
        })
    }

    /// `state` as measured.
    pub fn measure(&mut self, state: PositionState) -> PositionState {
        let rng = &mut self.rng;
        let (pos, vel) = (self.pos, self.vel);
        [
            state[0] + pos.sample(rng),
            state[1] + pos.sample(rng),
            state[2] + vel.sample(rng),
            state[3] + vel.sample(rng),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_noise_the_state_is_measured_exactly() {
        let mut sensor = Sensor::new(Noise::default()).unwrap();
        assert_eq!(sensor.measure([1.0, 2.0, 0.3, -0.1]), [1.0, 2.0, 0.3, -0.1]);
    }

    #[test]
    fn noise_is_repeatable_from_its_seed_and_of_the_asked_size() {
        let noise = Noise {
            pos: 0.01,
            vel: 0.1,
            seed: 7,
        };
        let (mut a, mut b) = (Sensor::new(noise).unwrap(), Sensor::new(noise).unwrap());
        let n = 4000;
        let mut sq = [0.0; 4];
        for _ in 0..n {
            let m = a.measure([0.0; 4]);
            assert_eq!(m, b.measure([0.0; 4]));
            for (s, v) in sq.iter_mut().zip(m) {
                *s += v * v / n as f64;
            }
        }
        let sd = sq.map(f64::sqrt);
        assert!(sd[..2].iter().all(|s| (s - 0.01).abs() < 0.001), "{sd:?}");
        assert!(sd[2..].iter().all(|s| (s - 0.1).abs() < 0.01), "{sd:?}");
        assert!(Sensor::new(Noise { pos: -1.0, ..noise }).is_err());
    }
}
