//! Funnel tubes in the plane, shared by Figs. 3 and 4: the XY projection of
//! a funnel tube is the union of disks of its position radius around the
//! reference, in whatever frame the reference is given.

use plotters::style::ShapeStyle;

use super::plan::PlanFigure;
use crate::funnel::Funnel;

/// Time step of drawn reference paths (s): smooth at figure scale.
pub(super) const PATH_STEP: f64 = 0.02;
/// Discs drawn per funnel sample interval. The funnel's radii are linear
/// between samples, so its tubes are continuous; discs at the samples alone
/// would scallop the tube wherever its radius is near the distance the
/// reference moves in one step.
pub(super) const TUBE_SUBSTEPS: usize = 5;

/// A disk in the plane (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Disc {
    pub center: [f64; 2],
    pub radius: f64,
}

impl Disc {
    /// Whether `other` lies inside this disk.
    fn holds(&self, other: &Disc) -> bool {
        let d = (self.center[0] - other.center[0]).hypot(self.center[1] - other.center[1]);
        d + other.radius <= self.radius
    }
}

/// Disks of `radius(t)` around `center(t)` from the funnel's first sample to
/// its last, [`TUBE_SUBSTEPS`] per sample interval.
pub(super) fn discs_along(
    funnel: &Funnel,
    center: impl Fn(f64) -> [f64; 2],
    radius: impl Fn(f64) -> f64,
) -> Vec<Disc> {
    let h = funnel.step / TUBE_SUBSTEPS as f64;
    let n = (funnel.nominal.len() - 1) * TUBE_SUBSTEPS + 1;
    (0..n)
        .map(|k| {
            let t = k as f64 * h;
            Disc {
                center: center(t),
                radius: radius(t),
            }
        })
        .collect()
}

/// `discs` without those inside a neighbour that is kept: the same union
/// with far fewer shapes where the reference is slow (a hold's disks all
/// lie inside its widest one).
pub(super) fn without_covered(discs: &[Disc]) -> Vec<Disc> {
    let forward = keep_uncovered(discs.iter().copied());
    let mut kept = keep_uncovered(forward.into_iter().rev());
    kept.reverse();
    kept
}

/// One pass: drop each disk the last kept one holds; a kept disk that the
/// next one holds is replaced by it.
fn keep_uncovered(discs: impl Iterator<Item = Disc>) -> Vec<Disc> {
    let mut kept: Vec<Disc> = Vec::new();
    for d in discs {
        match kept.last_mut() {
            Some(last) if last.holds(&d) => {}
            Some(last) if d.holds(last) => *last = d,
            _ => kept.push(d),
        }
    }
    kept
}

/// Draw `discs` as disks in `style` (opaque, so a tube reads as one area).
pub(super) fn draw_tube(fig: &mut PlanFigure, discs: &[Disc], style: ShapeStyle) {
    for d in discs {
        fig.circle(d.center, d.radius, style);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pruning_drops_only_covered_disks() {
        let d = |x: f64, r: f64| Disc {
            center: [x, 0.0],
            radius: r,
        };
        // A growing pile at the origin, then a disk out at 1.
        let discs = [d(0.0, 0.1), d(0.0, 0.3), d(0.05, 0.2), d(1.0, 0.1)];
        assert_eq!(without_covered(&discs), vec![d(0.0, 0.3), d(1.0, 0.1)]);
        // Every dropped disk lies in a kept one.
        let kept = without_covered(&discs);
        assert!(discs.iter().all(|x| kept.iter().any(|k| k.holds(x))));
        assert!(without_covered(&[]).is_empty());
    }
}
