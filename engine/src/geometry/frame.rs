//! The canonical frame (DESIGN §3): Y up, centred, scaled uniformly so the bounding box fits
//! [-0.9, 0.9]^3. The transform is kept so results can go back to the input's frame.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Half the edge of the cube the canonical frame fits shapes into.
pub const CANONICAL_HALF_EXTENT: f32 = 0.9;

/// A uniform scale and translation: `canonical = (input - center) * scale`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CanonicalFrame {
    /// Centre of the input's bounding box, in input coordinates.
    pub center: Vec3,
    /// Uniform scale from input units to canonical units.
    pub scale: f32,
}

impl Default for CanonicalFrame {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl CanonicalFrame {
    /// The frame of a shape that is already canonical.
    pub const IDENTITY: Self = Self {
        center: Vec3::ZERO,
        scale: 1.0,
    };

    /// The frame that centres the box `[min, max]` and fits its longest side to 1.8.
    ///
    /// A degenerate (single point) box gets scale 1. Returns `None` for non-finite bounds.
    pub fn from_bounds(min: Vec3, max: Vec3) -> Option<Self> {
        if !(min.is_finite() && max.is_finite()) || min.cmpgt(max).any() {
            return None;
        }
        let extent = (max - min).max_element();
        let scale = if extent > 0.0 {
            2.0 * CANONICAL_HALF_EXTENT / extent
        } else {
            1.0
        };
        Some(Self {
            center: 0.5 * (min + max),
            scale,
        })
    }

    /// Input coordinates to canonical coordinates.
    #[inline]
    pub fn canonical_from_input(&self, p: Vec3) -> Vec3 {
        (p - self.center) * self.scale
    }

    /// Canonical coordinates back to input coordinates.
    #[inline]
    pub fn input_from_canonical(&self, p: Vec3) -> Vec3 {
        p / self.scale + self.center
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_longest_side_and_round_trips() {
        let f = CanonicalFrame::from_bounds(Vec3::new(1.0, 2.0, 3.0), Vec3::new(5.0, 3.0, 4.0))
            .expect("finite bounds");
        let lo = f.canonical_from_input(Vec3::new(1.0, 2.0, 3.0));
        let hi = f.canonical_from_input(Vec3::new(5.0, 3.0, 4.0));
        assert!((lo.x + 0.9).abs() < 1e-6 && (hi.x - 0.9).abs() < 1e-6);
        assert!((lo.y + hi.y).abs() < 1e-6);
        let p = Vec3::new(2.5, 2.2, 3.9);
        assert!((f.input_from_canonical(f.canonical_from_input(p)) - p).length() < 1e-5);
        assert!(CanonicalFrame::from_bounds(Vec3::NAN, Vec3::ONE).is_none());
    }
}
