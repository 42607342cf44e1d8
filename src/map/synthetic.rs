//! Seeded random maps for benchmarks and property tests.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::shapes::Solid;

/// Bump when the generator changes, so old versions never name new maps.
const GENERATOR: u32 = 1;

/// The canonical description that a synthetic map's version hashes.
pub(crate) fn description(size: f64, obstacles: usize, seed: u64) -> String {
    format!("gracenav synthetic map, generator {GENERATOR}: {size:?} m square, {obstacles} obstacles, seed {seed}")
}

/// `obstacles` boxes and discs in the square [0, size]², each wholly inside
/// it. Sizes scale with the mean spacing `size / √obstacles` (half-sizes
/// 5–20 % of it), so obstacles cover at most about an eighth of the square
/// whatever the count, and free space always remains.
pub(crate) fn solid(size: f64, obstacles: usize, seed: u64) -> Solid {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spacing = size / (obstacles.max(1) as f64).sqrt();
    let mut solid = Solid::default();
    for _ in 0..obstacles {
        let half = rng.random_range(0.05..0.2) * spacing;
        let center = [
            rng.random_range(half..size - half),
            rng.random_range(half..size - half),
        ];
        if rng.random_bool(0.5) {
            let [hx, hy] = [half, half * rng.random_range(0.4..1.0)];
            let half_extents = if rng.random_bool(0.5) { [hx, hy] } else { [hy, hx] };
            solid.add_box(center, half_extents);
        } else {
            solid.add_circle(center, half);
        }
    }
    solid
}
