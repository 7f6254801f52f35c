//! The instruction set of the direct path and its kernels: AVX-512 (`avx512.rs`) where the CPU
//! has AVX-512F, else AVX2 + FMA (`avx2.rs`), else none (the im2col fallback).
//!
//! [`selected`] picks the set once per convolution pass and [`Forward`], [`WeightGrad`] and
//! [`pointwise`] build the kernels of that set (each checking the CPU feature itself), with the
//! same API for both, so the drivers in `direct.rs` are written once.
//!
//! The environment variable `CNS_CONV_ISA`, read once per process, overrides the choice (for
//! benchmarks, and to compare the paths on one machine): `avx512` (the default where
//! available), `avx2` (the AVX2 kernels even on an AVX-512 CPU), `none` (always the im2col
//! path). A set the CPU lacks means the im2col path. Tests select a set per thread with
//! `with_isa` instead, so that parallel tests do not affect each other.
//!
//! The safe wrappers live here, once for both sets: [`Forward`], [`WeightGrad`], [`Pointwise`],
//! [`Planar`] and [`PlanarWeight`] hold a kernel function pointer that only the set's own constructor
//! (`forward_kernel`, `weight_kernel`, `pointwise_kernel`, `planar_kernel`,
//! `planar_weight_kernel`, each checking the CPU feature) hands
//! out, and assert every kernel's bounds contract before calling it. That call is this file's
//! `unsafe`; the kernels themselves are in `avx512.rs` and `avx2.rs`.
#![allow(unsafe_code)]

use std::sync::OnceLock;

use super::{ForwardFn, PlanarFn, PlanarWeightFn, PointwiseFn, WeightFn, avx2, avx512};

/// Output channels per block of the packed layouts: one zmm register, two ymm.
pub(super) const LANES: usize = 16;

/// A SIMD instruction set with direct-path kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    /// AVX-512F: 16-lane zmm registers, 32 of them.
    Avx512,
    /// AVX2 + FMA: 8-lane ymm registers, 16 of them.
    Avx2,
}

impl Isa {
    /// Whether this CPU runs the set's kernels.
    pub(crate) fn available(self) -> bool {
        match self {
            Isa::Avx512 => avx512::available(),
            Isa::Avx2 => avx2::available(),
        }
    }
}

/// The set chosen for this process: the best available one, unless `CNS_CONV_ISA` says
/// otherwise (read once).
fn process_isa() -> Option<Isa> {
    static ISA: OnceLock<Option<Isa>> = OnceLock::new();
    *ISA.get_or_init(|| {
        let best = [Isa::Avx512, Isa::Avx2].into_iter().find(|i| i.available());
        match std::env::var("CNS_CONV_ISA").as_deref() {
            Err(_) | Ok("") | Ok("avx512") => best,
            Ok("avx2") => Some(Isa::Avx2).filter(|i| i.available()),
            Ok("none") => None,
            Ok(other) => {
                tracing::warn!("CNS_CONV_ISA={other:?} is not avx512, avx2 or none: ignored");
                best
            }
        }
    })
}

#[cfg(test)]
thread_local! {
    /// The set forced on this thread by `with_isa`, if any.
    static FORCED: std::cell::Cell<Option<Option<Isa>>> = const { std::cell::Cell::new(None) };
    /// Direct passes run on this thread since `with_isa` began: `[AVX-512, AVX2]`.
    static PASSES: std::cell::Cell<[usize; 2]> = const { std::cell::Cell::new([0; 2]) };
}

/// The set the direct path uses for a convolution pass started on this thread (`None`: the
/// im2col path).
pub(super) fn selected() -> Option<Isa> {
    #[cfg(test)]
    if let Some(forced) = FORCED.with(|f| f.get()) {
        return forced.filter(|i| i.available());
    }
    process_isa()
}

/// Counts a direct pass run with `isa` (for the tests).
pub(super) fn record(isa: Isa) {
    #[cfg(test)]
    PASSES.with(|p| {
        let mut n = p.get();
        n[isa as usize] += 1;
        p.set(n);
    });
    #[cfg(not(test))]
    let _ = isa;
}

/// Runs `f` with the direct path using `isa` on this thread (`None`: the im2col path; a set
/// the CPU lacks also means im2col) and returns its result with the number of direct passes
/// (forward, input gradient, weight gradient) it ran with `[AVX-512, AVX2]`. Convolutions
/// choose their set on the thread that calls them, so `f` sees only its own choice.
#[cfg(test)]
pub(crate) fn with_isa<R>(isa: Option<Isa>, f: impl FnOnce() -> R) -> (R, [usize; 2]) {
    let saved = (
        FORCED.with(|c| c.replace(Some(isa))),
        PASSES.with(|p| p.take()),
    );
    let out = f();
    let passes = PASSES.with(|p| p.replace(saved.1));
    FORCED.with(|c| c.set(saved.0));
    (out, passes)
}

/// A forward kernel of one set for voxel stride `xs`, `nb` blocks of 16 output channels and
/// tiles of `r` rows of `v` voxels.
#[derive(Clone, Copy)]
pub(super) struct Forward {
    /// From `forward_kernel` of the set, which returns it only when the CPU has the set.
    f: ForwardFn,
    xs: usize,
    nb: usize,
    v: usize,
    r: usize,
}

impl Forward {
    /// `(nb, v, r)` tiles compiled for `isa`: `nb` 16-channel blocks for `r` rows of `v`
    /// voxels. Each `(nb, v)` also has a one-row variant.
    pub fn tiles(isa: Isa) -> &'static [(usize, usize, usize)] {
        match isa {
            Isa::Avx512 => &avx512::FORWARD_TILES,
            Isa::Avx2 => &avx2::FORWARD_TILES,
        }
    }

    /// The kernel of `isa` for voxel stride `xs`, `nb` blocks of output channels and tiles of
    /// `r` rows of `v` voxels, or `None` if the CPU lacks the set or the combination is not
    /// compiled.
    pub fn new(isa: Isa, xs: usize, nb: usize, v: usize, r: usize) -> Option<Self> {
        let f = match isa {
            Isa::Avx512 => avx512::forward_kernel(xs, nb, v, r),
            Isa::Avx2 => avx2::forward_kernel(xs, nb, v, r),
        }?;
        Some(Self { f, xs, nb, v, r })
    }

    /// Rows per tile.
    pub fn rows(&self) -> usize {
        self.r
    }

    /// Voxels per tile.
    pub fn voxels(&self) -> usize {
        self.v
    }

    /// Computes one tile (see `forward_tile`): rows `row_step` apart of voxels starting at
    /// `x[base..]`, into `out[..r * v * nb * 16]`, with `c` channels per tap and the weights `w`
    /// (`[taps][c][nb * 16]`).
    pub fn run(
        &self,
        x: &[f32],
        (base, row_step): (usize, usize),
        taps: &[usize],
        c: usize,
        w: &[f32],
        out: &mut [f32],
    ) {
        let reach = (self.r - 1) * row_step
            + taps.iter().max().copied().unwrap_or(0)
            + (self.v - 1) * self.xs
            + c;
        assert!(
            base + reach <= x.len(),
            "direct conv: input tile out of bounds"
        );
        assert!(w.len() >= taps.len() * c * self.nb * LANES);
        assert!(out.len() >= self.r * self.v * self.nb * LANES);
        // SAFETY: `new` took `f` from its set's `forward_kernel`, which checked the CPU
        // feature; the asserts above are the kernel's bounds contract.
        unsafe {
            (self.f)(
                x.as_ptr().add(base),
                row_step,
                taps,
                c,
                w.as_ptr(),
                out.as_mut_ptr(),
            )
        }
    }
}

/// A weight-gradient kernel of one set for `nb` blocks of output-gradient channels and `cb`
/// input channels.
#[derive(Clone, Copy)]
pub(super) struct WeightGrad {
    /// From `weight_kernel` of the set, which returns it only when the CPU has the set.
    f: WeightFn,
    nb: usize,
    cb: usize,
}

impl WeightGrad {
    /// The kernel of `isa` for `nb` blocks of output-gradient channels and `cb` input channels,
    /// or `None` if the CPU lacks the set or `(nb, cb)` is not compiled.
    pub fn new(isa: Isa, nb: usize, cb: usize) -> Option<Self> {
        let f = match isa {
            Isa::Avx512 => avx512::weight_kernel(nb, cb),
            Isa::Avx2 => avx2::weight_kernel(nb, cb),
        }?;
        Some(Self { f, nb, cb })
    }

    /// Accumulates one block (see `weight_tile`): `cb` channels starting at `x[off..]` for the
    /// rows of voxels starting at `off + rows[i]`, `n` voxels `xs` apart per row, against `dy`
    /// (`[rows][n][nb * 16]`), into `out[..cb * nb * 16]`.
    pub fn run(
        &self,
        x: &[f32],
        off: usize,
        rows: &[usize],
        (n, xs): (usize, usize),
        dy: &[f32],
        out: &mut [f32],
    ) {
        assert!(n > 0);
        let reach = rows.iter().max().copied().unwrap_or(0) + (n - 1) * xs + self.cb;
        assert!(
            off + reach <= x.len(),
            "direct conv: input rows out of bounds"
        );
        assert!(dy.len() >= rows.len() * n * self.nb * LANES);
        assert!(out.len() >= self.cb * self.nb * LANES);
        // SAFETY: `new` took `f` from its set's `weight_kernel`, which checked the CPU feature;
        // the asserts above are the kernel's bounds contract.
        unsafe {
            (self.f)(
                x.as_ptr().add(off),
                rows,
                n,
                xs,
                dy.as_ptr(),
                out.as_mut_ptr(),
            )
        }
    }
}

/// The pointwise kernel of one set: 16 voxels by 16 output channels on channels-first data.
#[derive(Clone, Copy)]
pub(super) struct Pointwise {
    /// From `pointwise_kernel` of the set, which returns it only when the CPU has the set.
    f: PointwiseFn,
}

/// The pointwise kernel of `isa`, or `None` if the CPU lacks the set.
pub(super) fn pointwise(isa: Isa) -> Option<Pointwise> {
    let f = match isa {
        Isa::Avx512 => avx512::pointwise_kernel(),
        Isa::Avx2 => avx2::pointwise_kernel(),
    }?;
    Some(Pointwise { f })
}

impl Pointwise {
    /// `out[o * 16 + l] = sum over kk < k of w[kk * w_stride + o] * a[kk * a_stride + l]`
    /// (`o, l < 16`).
    pub fn run(
        &self,
        (a, a_stride): (&[f32], usize),
        k: usize,
        (w, w_stride): (&[f32], usize),
        out: &mut [f32],
    ) {
        assert!(k > 0);
        assert!(
            (k - 1) * a_stride + LANES <= a.len(),
            "pointwise: input out of bounds"
        );
        assert!(
            (k - 1) * w_stride + LANES <= w.len(),
            "pointwise: weights out of bounds"
        );
        assert!(out.len() >= LANES * LANES);
        // SAFETY: `pointwise` took `f` from its set's `pointwise_kernel`, which checked the CPU
        // feature; the asserts above are the kernel's bounds contract.
        unsafe {
            (self.f)(
                a.as_ptr(),
                a_stride,
                k,
                w.as_ptr(),
                w_stride,
                out.as_mut_ptr(),
            )
        }
    }
}

/// A planar forward kernel of one set (`planar_tile`): `nv` vectors of `lanes` voxels along x
/// times `ob` output channels, on channels-first data.
#[derive(Clone, Copy)]
pub(super) struct Planar {
    /// From `planar_kernel` of the set, which returns it only when the CPU has the set.
    f: PlanarFn,
    nv: usize,
    ob: usize,
    lanes: usize,
}

impl Planar {
    /// The set's tile of several vectors and its one-vector variant, or `None` if the CPU
    /// lacks the set.
    pub fn new(isa: Isa) -> Option<(Self, Self)> {
        let ((nv, ob), lanes) = match isa {
            Isa::Avx512 => (avx512::PLANAR_TILE, LANES),
            Isa::Avx2 => (avx2::PLANAR_TILE, avx2::HALF),
        };
        let make = |nv: usize| {
            let f = match isa {
                Isa::Avx512 => avx512::planar_kernel(nv, ob),
                Isa::Avx2 => avx2::planar_kernel(nv, ob),
            }?;
            Some(Self { f, nv, ob, lanes })
        };
        Some((make(nv)?, make(1)?))
    }

    /// Voxel vectors per tile.
    pub fn vectors(&self) -> usize {
        self.nv
    }

    /// Output channels per tile.
    pub fn outputs(&self) -> usize {
        self.ob
    }

    /// Voxels per vector.
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// `out[(oi * nv + j) * lanes + l] = sum over kk of x[bases[j] + offs[kk] + l] *
    /// w[kk * ob + oi]`.
    pub fn run(&self, x: &[f32], bases: &[usize], offs: &Offsets, w: &[f32], out: &mut [f32]) {
        assert_eq!(bases.len(), self.nv, "planar conv: one base per vector");
        let reach = bases.iter().max().copied().unwrap_or(0) + offs.max + self.lanes;
        assert!(reach <= x.len(), "planar conv: input tile out of bounds");
        assert!(w.len() >= offs.list.len() * self.ob);
        assert!(out.len() >= self.ob * self.nv * self.lanes);
        // SAFETY: `new` took `f` from its set's `planar_kernel`, which checked the CPU
        // feature; the asserts above are the kernel's bounds contract.
        unsafe { (self.f)(x.as_ptr(), bases, &offs.list, w.as_ptr(), out.as_mut_ptr()) }
    }
}

/// The offsets a planar forward kernel reads at (every input channel and tap), with their
/// largest, found once for the many tiles of a pass.
pub(super) struct Offsets {
    list: Vec<usize>,
    max: usize,
}

impl Offsets {
    pub fn new(list: Vec<usize>) -> Self {
        let max = list.iter().max().copied().unwrap_or(0);
        Self { list, max }
    }
}

/// The segments `[input offset, output-gradient offset, voxels]` of a planar weight gradient,
/// with their bounds, found once for the many calls of a pass (each on a range of them).
pub(super) struct Segments {
    list: Vec<[usize; 3]>,
    /// Largest input offset, largest end of an output-gradient segment, most voxels.
    max: [usize; 3],
}

impl Segments {
    pub fn new(list: Vec<[usize; 3]>) -> Self {
        let max = list.iter().fold([0; 3], |m, &[xs, ds, n]| {
            [m[0].max(xs), m[1].max(ds + n), m[2].max(n)]
        });
        Self { list, max }
    }
}

/// A planar weight-gradient kernel of one set (`planar_weight_tile`): `tb` taps times `ob`
/// output-gradient channels, summed over segments of at most `lanes` voxels.
#[derive(Clone, Copy)]
pub(super) struct PlanarWeight {
    /// From `planar_weight_kernel` of the set, which returns it only when the CPU has the set.
    f: PlanarWeightFn,
    tb: usize,
    ob: usize,
    lanes: usize,
}

impl PlanarWeight {
    /// The set's kernel of `tb` taps (3 or 1) whose channel blocks waste the fewest slots on
    /// `o` output-gradient channels, or `None` if the CPU lacks the set or no such tile is
    /// compiled.
    pub fn new(isa: Isa, tb: usize, o: usize) -> Option<Self> {
        let (tiles, lanes): (&[(usize, usize)], usize) = match isa {
            Isa::Avx512 => (&avx512::PLANAR_WEIGHT_TILES, LANES),
            Isa::Avx2 => (&avx2::PLANAR_WEIGHT_TILES, avx2::HALF),
        };
        let &(tb, ob) = tiles
            .iter()
            .filter(|t| t.0 == tb)
            .min_by_key(|t| (o.div_ceil(t.1) * t.1, usize::MAX - t.1))?;
        let f = match isa {
            Isa::Avx512 => avx512::planar_weight_kernel(tb, ob),
            Isa::Avx2 => avx2::planar_weight_kernel(tb, ob),
        }?;
        Some(Self { f, tb, ob, lanes })
    }

    /// Output-gradient channels per tile.
    pub fn outputs(&self) -> usize {
        self.ob
    }

    /// Voxels per vector (the most a segment may have).
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// `out[(t * ob + oi) * lanes + l] += sum over the segments [xs, ds, n] of `range` with
    /// l < n of x[xs + taps[t] + l] * dy[ds + ochan[oi] + l]`: lane-wise partial sums.
    pub fn run(
        &self,
        (x, dy): (&[f32], &[f32]),
        (segs, range): (&Segments, std::ops::Range<usize>),
        taps: &[usize],
        ochan: &[usize],
        out: &mut [f32],
    ) {
        assert_eq!(
            taps.len(),
            self.tb,
            "planar weight grad: one offset per tap"
        );
        assert_eq!(
            ochan.len(),
            self.ob,
            "planar weight grad: one offset per channel"
        );
        let (tap_max, chan_max) = (
            taps.iter().max().copied().unwrap_or(0),
            ochan.iter().max().copied().unwrap_or(0),
        );
        // The bounds of all the segments bound those of the range.
        let [xs, dy_end, n] = segs.max;
        assert!(n <= self.lanes, "planar weight grad: segment too long");
        assert!(
            xs + tap_max + self.lanes <= x.len(),
            "planar weight grad: input out of bounds"
        );
        assert!(
            dy_end + chan_max <= dy.len(),
            "planar weight grad: output gradient out of bounds"
        );
        let segs = &segs.list[range];
        assert!(out.len() >= self.tb * self.ob * self.lanes);
        // SAFETY: `new` took `f` from its set's `planar_weight_kernel`, which checked the CPU
        // feature; the asserts above are the kernel's bounds contract.
        unsafe { (self.f)(x.as_ptr(), dy.as_ptr(), segs, taps, ochan, out.as_mut_ptr()) }
    }
}
