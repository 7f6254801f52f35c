//! Timestep respacing: which timesteps an `n`-step sampler visits when it starts at `t`.

/// The strictly decreasing timesteps at which an `n_steps` sampler calls the model when it
/// starts from `x_{up_to}` (e.g. `up_to = 200`, the edit's t; `T - 1` from pure noise).
///
/// Convention ("trailing" spacing, Lin et al. 2024, "Common diffusion noise schedules and
/// sample steps are flawed", table 2): the chain of levels `up_to, up_to - 1, .., 0, clean`
/// (`up_to + 1` steps in full) is cut into `n_steps` equal strides of `(up_to + 1) / n_steps`,
/// rounded half up, counted from the top:
///
/// `t_i = up_to - round(i (up_to + 1) / n_steps)` for `i = 0..n_steps`.
///
/// - The first entry is always `up_to` (the sampler starts exactly where `x_t` is).
/// - The last step always goes from the last entry to the clean sample (`t_prev = None` in
///   [`NoiseSchedule::ddim_step`](super::NoiseSchedule::ddim_step)); that implicit target is
///   not in the list, so the list has exactly one entry per model call.
/// - `0` is included only when the stride is below 1.5 (in particular when every timestep
///   is used); otherwise the last entry is about one stride above the clean sample, e.g.
///   `(1000, 4, 200)` gives `[200, 150, 99, 49]` and `(1000, 50, 999)` gives
///   `[999, 979, .., 19]`. (diffusers' "leading" spacing would instead start below `up_to`
///   and end at 0, wasting its last model call on the tiny `0 -> clean` step.)
/// - `n_steps = 1` gives `[up_to]`: one step straight to the clean sample.
/// - `n_steps > up_to + 1` is clamped to `up_to + 1`: `[up_to, up_to - 1, .., 0]`, the full
///   chain (DDIM with `eta = 1` on it is ancestral DDPM).
///
/// Errors ([`crate::Error::Invalid`]): `n_steps == 0`, or `up_to >= num_train_timesteps`.
pub fn respaced_timesteps(
    num_train_timesteps: usize,
    n_steps: usize,
    up_to: usize,
) -> crate::Result<Vec<usize>> {
    if n_steps == 0 {
        return Err(crate::Error::Invalid(
            "respacing: n_steps must be at least 1".into(),
        ));
    }
    if up_to >= num_train_timesteps {
        return Err(crate::Error::Invalid(format!(
            "respacing: start timestep {up_to} out of range 0..{num_train_timesteps}"
        )));
    }
    let levels = up_to + 1;
    let n = n_steps.min(levels);
    // round(i * levels / n), half up, in exact integer arithmetic; <= up_to for i < n.
    Ok((0..n)
        .map(|i| up_to - (2 * i * levels + n) / (2 * n))
        .collect())
}
