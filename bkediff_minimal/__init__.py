"""bkediff_minimal: a small library that teaches and reproduces "Kolmogorov Regression for Robust Diffusion Policies".

One module per concept of the paper: `kernels` (Matérn family, Gram matrices, stable Cholesky), `spectra` (Mercer
spectra by Nyström), `noise` (colored noise: substitutions I and III), `losses` (MSE, Cameron-Martin, mixed:
substitution II), `diffusion` (schedules and colored DDPM/DDIM), `ou` (the OU process in Mercer modes), `residual`
(Kolmogorov residuals and the inter-step drift), `nets`, `pusht`, `conwip`, `hj`, `experiments` (profiles, cache)
and `report` (the claims registry).
"""
__version__ = "0.1.0"
