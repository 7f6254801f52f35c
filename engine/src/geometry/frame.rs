//! The canonical frame (DESIGN §3): Y up, centred, scaled uniformly so the bounding box fits
//! [-0.9, 0.9]^3. The transform is kept so results can go back to the input's frame.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::mesh::TriMesh;

/// Half the edge of the cube the canonical frame fits shapes into.
pub const CANONICAL_HALF_EXTENT: f32 = 0.9;

/// The largest shape extent framed: differences of its coordinates stay finite in f32.
pub const MAX_EXTENT: f32 = 1e37;

/// The smallest shape extent framed (above 0): its coordinates and their differences stay
/// normal f32 numbers (subnormals start near 1.2e-38 and lose precision).
pub const MIN_EXTENT: f32 = 1e-30;

/// A uniform scale and translation: `canonical = (input - center) * scale`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// A degenerate (single point) box gets scale 1. Returns `None` when [`Self::fit`]
    /// refuses the box.
    pub fn from_bounds(min: Vec3, max: Vec3) -> Option<Self> {
        Self::fit(min, max).ok()
    }

    /// [`Self::from_bounds`], saying why a box cannot be framed: non-finite or inverted
    /// bounds, a box too large for f32 arithmetic (its extent overflows) or too small for it
    /// (the scale would overflow, or positions underflow to subnormals).
    pub fn fit(min: Vec3, max: Vec3) -> Result<Self, String> {
        if !(min.is_finite() && max.is_finite()) || min.cmpgt(max).any() {
            return Err(format!("the bounds {min} to {max} are not a finite box"));
        }
        // In f64: the extent of a box near f32::MAX overflows f32.
        let extent = (max.as_dvec3() - min.as_dvec3()).max_element();
        if extent > f64::from(MAX_EXTENT) {
            return Err(format!(
                "the shape is {extent:.3e} units across, more than f32 arithmetic can work \
                 with (at most {MAX_EXTENT:e}): scale it down"
            ));
        }
        let scale = if extent > 0.0 {
            if extent < f64::from(MIN_EXTENT) {
                return Err(format!(
                    "the shape is {extent:.3e} units across, too small for f32 arithmetic \
                     (at least {MIN_EXTENT:e}): scale it up"
                ));
            }
            (2.0 * f64::from(CANONICAL_HALF_EXTENT) / extent) as f32
        } else {
            1.0
        };
        Ok(Self {
            center: (0.5 * (min.as_dvec3() + max.as_dvec3())).as_vec3(),
            scale,
        })
    }

    /// Input coordinates to canonical coordinates.
    #[inline]
    pub fn canonical_from_input(&self, p: Vec3) -> Vec3 {
        (p - self.center) * self.scale
    }

    /// A mesh in canonical coordinates moved back into the input's (the one transform every
    /// export, preview and decode writes through; unit normals are unchanged by a uniform scale
    /// and a translation).
    pub fn mesh_to_input(&self, mesh: &TriMesh) -> TriMesh {
        let mut out = mesh.clone();
        for p in &mut out.positions {
            *p = self.input_from_canonical(*p);
        }
        out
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

    /// Boxes f32 cannot work with are refused with what to do, not framed into infinities.
    #[test]
    fn boxes_beyond_f32_are_refused_with_the_reason() {
        let huge = CanonicalFrame::fit(Vec3::splat(-3e38), Vec3::splat(3e38)).unwrap_err();
        assert!(huge.contains("scale it down"), "{huge}");
        let tiny = CanonicalFrame::fit(Vec3::ZERO, Vec3::splat(1e-44)).unwrap_err();
        assert!(tiny.contains("scale it up"), "{tiny}");
        // Near the limits, but inside them: finite frames that map the box into the cube.
        for (lo, hi) in [
            (Vec3::splat(1e36), Vec3::splat(5e36)),
            (Vec3::ZERO, Vec3::splat(1e-29)),
        ] {
            let f = CanonicalFrame::fit(lo, hi).expect("framed");
            assert!(f.center.is_finite() && f.scale.is_finite() && f.scale > 0.0);
            let c = f.canonical_from_input(hi);
            assert!((c.x - 0.9).abs() < 1e-3, "{c}");
        }
    }
}
