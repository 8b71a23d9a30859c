"""Resolution independence, measured (chapter 06): data with computable truth, exact laws, distances, bounds.

Modules: `laws` (data laws and the arms' noise), `exact` (exact laws of affine samplers), `distances`,
`girsanov` (the discrete Girsanov bound), `experiment` (chapter 06's cached experiment and its arms). Every public
name is importable from the package.

The paper's Theorem 1 (claim T7) bounds TV(mu_theta, mu_data) by C1 sqrt(L_CM) + C2 e^{-T/2} with constants
independent of the resolution. To measure what happens as the grid refines, everything here is defined on [0, 1]
and discretized on the grid t_i = i/(t_p - 1) of any size:

* **Data laws.** `GPLaw` is a Gaussian process N(m, Sigma) with a Matérn covariance and a mean function; `TARGETS`
  holds laws equivalent to the colored noise law N(0, C) in the limit (Feldman-Hájek: same Matérn smoothness and
  sigma^2 / l^{2 nu}, Zhang 2004; a mean in the Cameron-Martin space) and laws singular to it (rougher or smoother
  Matérn, a mean with a kink, outside the Cameron-Martin space); `GPMixture` a two-component mixture.
* **Exact laws of samplers.** A denoiser that is affine in x at every step, eps(x, t) = G_t x + c_t (the exact
  denoiser of Gaussian data, or an `FNO1d` with ``activation=None``), makes every DDPM step affine, so the
  sampler's output is exactly Gaussian: `affine_maps` reads (G_t, c_t) off the model, `sampler_law` propagates the
  mean and covariance (the mean-carrying form of `diffusion.exact_output_covariance`).
* **Distances.** KL in closed form (`spectra.gaussian_kl`), the Hellinger affinity in closed form and the two-sided
  TV bounds it gives, TV by Monte Carlo with its standard error, and for the mixture the energy distance in
  L^2[0, 1] (by quadrature, so it has a limit as the grid refines) with a block standard error.
* **The Girsanov bound** (`girsanov_bound`), discretized exactly by the chain rule of KL along the DDPM chain:

      KL(q_0 || p_0) <= KL(q_{N-1} || N(0, C)) + sum_{t>=1} D_t + 1/2 sum_{t>=1} w_t E||C^{-1/2}(eps_theta - eps*)||^2,

  q the forward (data) chain, p the sampler's, level 0 the last noisy level; D_t is the time-discretization term
  (the DDPM reverse kernel's variance beta_tilde_t C against the true one) and w_t = beta_t / (alpha_t (1 - abar_{t-1}))
  ~ ds / sigma_s^2, the discretization of 1/2 int E||C^{-1/2}(.)||^2 / sigma_s^2 ds. Pinsker then bounds the TV.

`run_resolution` is the experiment of chapter 06 (cached): affine FNOs trained at one resolution in every arm
(white or colored noise, MSE or Cameron-Martin loss, literal or xi-parameterized) and sampled at many, the same arms
trained at each resolution with the same budget, the exact denoiser as the ceiling, and nonlinear FNOs on the
mixture. `t7_rule` turns its numbers into the status of claim T7.
"""
from ..spectra import mercer_spectrum  # chapter 06 reads the spectrum beside the laws
from .distances import (
    cm_norm_per_entry,
    energy_distance,
    gaussian_bhattacharyya,
    gaussian_distances,
    gaussian_tv_mc,
    mode_variances,
)
from .exact import affine_maps, exact_denoiser, exact_maps, level_law, sampler_law
from .experiment import (
    ARMS,
    ResolutionConfig,
    XiOutput,
    evaluate_affine,
    make_model,
    model_maps,
    run_resolution,
    train_arm,
)
from .girsanov import girsanov_bound, model_losses
from .laws import MAIN_TARGET, NOISE_LENGTH_SCALE, NOISE_NU, NOISE_VARIANCE, TARGETS, GPLaw, GPMixture, make_noise

__all__ = [
    'NOISE_NU', 'NOISE_LENGTH_SCALE', 'NOISE_VARIANCE', 'make_noise', 'GPLaw', 'TARGETS', 'MAIN_TARGET',
    'GPMixture', 'exact_denoiser', 'exact_maps', 'affine_maps', 'sampler_law', 'level_law',
    'gaussian_bhattacharyya', 'gaussian_tv_mc', 'gaussian_distances', 'energy_distance', 'cm_norm_per_entry',
    'mode_variances', 'model_losses', 'girsanov_bound', 'ARMS', 'XiOutput', 'ResolutionConfig', 'make_model',
    'train_arm', 'evaluate_affine', 'model_maps', 'run_resolution', 'mercer_spectrum',
]
