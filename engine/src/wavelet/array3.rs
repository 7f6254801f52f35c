//! A dense 3D array of `f32` in numpy C order, the data type of the wavelet transforms.

use crate::geometry::Volume;
use crate::{Error, Result};

/// A dense `shape[0] x shape[1] x shape[2]` array, x-major: element `(i, j, k)` is
/// `data[(i * shape[1] + j) * shape[2] + k]`, the memory order of a C-ordered numpy array
/// indexed `[i, j, k]` (and of [`Volume`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Array3 {
    /// Extent along each axis.
    pub shape: [usize; 3],
    /// Values, x-major (`data[(i * shape[1] + j) * shape[2] + k]`).
    pub data: Vec<f32>,
}

impl Array3 {
    /// An array of the given shape filled with zeros.
    pub fn zeros(shape: [usize; 3]) -> Self {
        Self {
            shape,
            data: vec![0.0; shape.iter().product()],
        }
    }

    /// An array whose element `(i, j, k)` is `f(i, j, k)`.
    pub fn from_fn(shape: [usize; 3], mut f: impl FnMut(usize, usize, usize) -> f32) -> Self {
        let mut data = Vec::with_capacity(shape.iter().product());
        for i in 0..shape[0] {
            for j in 0..shape[1] {
                for k in 0..shape[2] {
                    data.push(f(i, j, k));
                }
            }
        }
        Self { shape, data }
    }

    /// Number of elements (`shape[0] * shape[1] * shape[2]`).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether some axis has extent zero.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Linear index of element `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (i * self.shape[1] + j) * self.shape[2] + k
    }

    /// Element `(i, j, k)`.
    #[inline]
    pub fn get(&self, i: usize, j: usize, k: usize) -> f32 {
        self.data[self.index(i, j, k)]
    }

    /// Sets element `(i, j, k)`.
    #[inline]
    pub fn set(&mut self, i: usize, j: usize, k: usize, v: f32) {
        let idx = self.index(i, j, k);
        self.data[idx] = v;
    }

    /// Largest absolute element-wise difference to `other` (infinity if the shapes differ).
    pub fn max_abs_diff(&self, other: &Array3) -> f32 {
        if self.shape != other.shape || self.data.len() != other.data.len() {
            return f32::INFINITY;
        }
        self.data
            .iter()
            .zip(&other.data)
            .fold(0.0_f32, |m, (a, b)| m.max((a - b).abs()))
    }

    /// Checks that the array is non-empty and `data` holds exactly `shape` elements.
    pub fn validate(&self) -> Result<()> {
        if self.shape.contains(&0) {
            return Err(Error::Invalid(format!(
                "array shape {:?} has an empty axis",
                self.shape
            )));
        }
        if self.data.len() != self.len() {
            return Err(Error::Invalid(format!(
                "array of shape {:?} needs {} values, has {}",
                self.shape,
                self.len(),
                self.data.len()
            )));
        }
        Ok(())
    }
}

impl From<Volume> for Array3 {
    fn from(v: Volume) -> Self {
        Self {
            shape: [v.n; 3],
            data: v.data,
        }
    }
}

impl From<&Volume> for Array3 {
    fn from(v: &Volume) -> Self {
        Self {
            shape: [v.n; 3],
            data: v.data.clone(),
        }
    }
}

impl TryFrom<Array3> for Volume {
    type Error = Error;

    /// Fails with [`Error::Invalid`] unless the array is cubic and holds `n^3` values.
    fn try_from(a: Array3) -> Result<Self> {
        let [n, n1, n2] = a.shape;
        if n != n1 || n != n2 || a.data.len() != n * n * n {
            return Err(Error::Invalid(format!(
                "a volume needs a cubic array, got shape {:?} with {} values",
                a.shape,
                a.data.len()
            )));
        }
        Ok(Volume { n, data: a.data })
    }
}
