//! Drag (DESIGN §4, the DragGAN scheme on F): motion supervision and point tracking, both in
//! F-cell coordinates, with targets recomputed from F_k at every step.
//!
//! - Motion supervision: Gamma = {p + u : p in Gamma(P_k, r1)}, V = F_k[Gamma(P_k, r1)]
//!   (stop-gradient), u the step toward the target B: the unit direction, shortened to the
//!   remaining distance so it never overshoots.
//! - Point tracking: P_{k+1} = argmin over q in Gamma(P_k, r2) of |F_{k+1}[q] - F_0[A]|_1.
//! - Stop once the tracked point is within the tolerance (0.5 F cell) of B.
//!
//! Gamma(P, r) is the set of points `P + o` over integer offsets `o` with `|o| <= r`.

use candle_core::Tensor;
use glam::Vec3;

use crate::cns::{FeatureTargets, sample_trilinear};
use crate::{Error, Result};

/// Motion supervision radius r1 (F cells).
pub const R1: f32 = 1.0;

/// Point tracking radius r2 (F cells).
pub const R2: f32 = 2.0;

/// Integer offsets of length at most `r`.
pub fn ball_offsets(r: f32) -> Vec<Vec3> {
    let k = r.floor() as i32;
    let mut out = Vec::new();
    for i in -k..=k {
        for j in -k..=k {
            for l in -k..=k {
                let o = Vec3::new(i as f32, j as f32, l as f32);
                if o.length() <= r + 1e-6 {
                    out.push(o);
                }
            }
        }
    }
    out
}

/// The state of one drag during the optimisation.
#[derive(Clone, Debug)]
pub struct DragState {
    /// The tracked point P_k (F cells).
    point: Vec3,
    /// The target B (F cells).
    target: Vec3,
    /// F_0 at the handle A (`[C, 1]`).
    handle_feature: Tensor,
    /// Arrival tolerance (F cells).
    tolerance: f32,
    /// Largest valid F-cell coordinate (points are clamped into the volume).
    max: Vec3,
    /// Whether F_k of this step has been used for tracking yet (the first step has P_0 = A).
    started: bool,
}

impl DragState {
    /// The path from the start point to the target, every half F cell (F cells): where the
    /// drag may change the shape.
    pub fn path(&self) -> Vec<Vec3> {
        let n = (self.point.distance(self.target) * 2.0).ceil().max(1.0) as usize;
        (0..=n)
            .map(|i| self.point.lerp(self.target, i as f32 / n as f32))
            .collect()
    }

    /// A drag from `handle` to `target` (F-cell coordinates) on a volume whose F0 is `f0`.
    pub fn new(handle: Vec3, target: Vec3, f0: &Tensor, tolerance: f32) -> Result<Self> {
        let c = |e: candle_core::Error| Error::from_candle("drag setup", e);
        let (_, _, nx, ny, nz) = f0.dims5().map_err(c)?;
        let handle_feature = sample_trilinear(f0, &[handle]).map_err(c)?;
        Ok(Self {
            point: handle,
            target,
            handle_feature,
            tolerance,
            max: Vec3::new((nx - 1) as f32, (ny - 1) as f32, (nz - 1) as f32),
            started: false,
        })
    }

    /// The tracked point (F cells).
    pub fn point(&self) -> Vec3 {
        self.point
    }

    /// True once the tracked point is within the tolerance of the target.
    pub fn arrived(&self) -> bool {
        self.point.distance(self.target) <= self.tolerance
    }

    /// Point tracking on the current F (skipped on the first step, where P_0 = A).
    pub fn track(&mut self, features: &Tensor) -> Result<()> {
        if !self.started {
            self.started = true;
            return Ok(());
        }
        let c = |e: candle_core::Error| Error::from_candle("drag tracking", e);
        let candidates: Vec<Vec3> = ball_offsets(R2)
            .into_iter()
            .map(|o| (self.point + o).clamp(Vec3::ZERO, self.max))
            .collect();
        let sampled = sample_trilinear(features, &candidates).map_err(c)?;
        let distance: Vec<f32> = sampled
            .broadcast_sub(&self.handle_feature)
            .and_then(|d| d.abs())
            .and_then(|d| d.sum(0))
            .and_then(|d| d.to_vec1::<f32>())
            .map_err(c)?;
        // Ties go to the candidate nearest the current point (offsets are listed by axis
        // order, so compare distances to keep the choice stable).
        let mut best = 0;
        for (i, d) in distance.iter().enumerate() {
            let better = *d < distance[best]
                || (*d == distance[best]
                    && candidates[i].distance(self.point) < candidates[best].distance(self.point));
            if better {
                best = i;
            }
        }
        self.point = candidates[best];
        Ok(())
    }

    /// Motion supervision targets from the current F: the patch around P_k, moved one step
    /// toward the target, should carry the patch's current values.
    pub fn supervision(&self, features: &Tensor) -> Result<FeatureTargets> {
        let c = |e: candle_core::Error| Error::from_candle("drag supervision", e);
        let to_target = self.target - self.point;
        let distance = to_target.length();
        let u = if distance > 1e-6 {
            to_target / distance * distance.min(1.0)
        } else {
            Vec3::ZERO
        };
        let patch: Vec<Vec3> = ball_offsets(R1)
            .into_iter()
            .map(|o| (self.point + o).clamp(Vec3::ZERO, self.max))
            .collect();
        let values = sample_trilinear(features, &patch).map_err(c)?.detach();
        let points = patch
            .iter()
            .map(|p| (*p + u).clamp(Vec3::ZERO, self.max))
            .collect();
        Ok(FeatureTargets { points, values })
    }
}
