"""Rules of the theory claims T1-T8 and of the spectral claims P14 and M1 (chapters 01-05).

Each rule takes what its chapter measured and returns a `Decision`; its thresholds are the constants below.
"""
from __future__ import annotations

import math

import numpy as np

from .registry import Decision, rule
from .stats import above

# T1: the paper's exponent and how close a fitted slope must be to count as it
T1_PAPER, T1_THEORY, T1_TOL = -3.0, -4.0, 0.25
# T2: largest |z| of the Monte Carlo moments that still counts as agreement (8 t_p comparisons of pure noise
# give a largest |z| of 3 to 3.5), and the correlation bound in units of 1/sqrt(N)
T2_Z_MAX, T2_CORR_UNITS = 5.0, 6.0
# T3: largest |z| of the Monte Carlo trace, and the quadrature agreement of sum lambda_k with int k(t,t) dt
T3_Z_MAX, T3_QUAD_TOL = 4.5, 1e-10
# T4: relative agreement of the spectral and the triangular-solve forms (an identity up to round-off)
T4_REL_TOL = 1e-6
# T5: a flat spectrum gives N to round-off; "small" for a fast decay: below this share of N
T5_FLAT_TOL, T5_SMALL_SHARE = 1e-9, 0.25
# T6: growth exponents (in t_p, over the finest grids) of a norm that diverges / stays bounded
T6_DIVERGES, T6_BOUNDED = 0.5, 0.2
# T7: a quantity grows with the resolution when it rises from the coarsest to the finest grid by more than
# stats.K_SE standard errors (`stats.above`)
# T8: the residual of a true solution vanishes (float64) and that of a perturbed one does not
T8_ZERO, T8_PERTURBED = 1e-6, 1e-3
#: The paper's values for P14 and M1 and the half-unit of their last digit (a value matches if it rounds to it)
SPECTRAL_PAPER = {"P14 trace": (2.8, 0.05, "tr"), "P14 r_eff": (4.0, 0.5, "r"), "M1 r_eff": (2.9, 0.05, "r"),
                  "P14 '2.8' read as an r_eff": (2.8, 0.05, "r")}
PROJECT_GRID = "[0,1], i/(t_p-1)"


@rule("T1")
def t1(*, slope: float, k_range, t_p: int, k_cross: int, slope_t16_all: dict, slope_t16_k2_15: float) -> Decision:
    """Reproduced if the fitted asymptotic slope is within T1_TOL of -3; the note says whether theory's -4 fits."""
    ok = abs(slope - T1_PAPER) <= T1_TOL
    theory = abs(slope - T1_THEORY) <= T1_TOL
    note = (f"Weyl's law for Matérn-3/2 in 1-D gives k^-4 and the fit {'agrees' if theory else 'does not agree'} "
            f"(within {T1_TOL}); the local slope is flatter than -3 only for k < {k_cross}. A -3 appears if one "
            f"fits all 16 eigenvalues of the t_p = 16 grid ({slope_t16_all['Nystrom']:.2f} Nyström, "
            f"{slope_t16_all['Gram']:.2f} Gram), mixing the pre-asymptotic corner with the grid-limited tail; "
            f"likely the paper's source. Rule: reproduced if |slope + 3| <= {T1_TOL}.")
    return Decision("T1", f"slope {slope:.2f} over k = {k_range[0]}..{k_range[1]} (Nyström, t_p = {t_p}); theory -4",
                    {"slope": slope, "k_range": list(k_range), "t_p": t_p, "slope_t16_k2_15": slope_t16_k2_15,
                     "slope_t16_all": slope_t16_all},
                    "reproduced" if ok else "not reproduced", note)


@rule("T2")
def t2(*, z_max: float, corr_max: float, t_p: int, n_times: int, n_mc: int) -> Decision:
    """Reproduced if every transition moment agrees with the formula within T2_Z_MAX standard errors and the
    modes are uncorrelated within T2_CORR_UNITS / sqrt(N)."""
    corr_tol = T2_CORR_UNITS / math.sqrt(n_mc)
    ok = z_max < T2_Z_MAX and corr_max < corr_tol
    note = ("Transition mean e^{-s/2} a_k(0) and variance lambda_k (1 - e^{-s}) "
            + ("within Monte Carlo error; stationary variance lambda_k." if ok else
               f"differ from the formula beyond Monte Carlo error (|z| {z_max:.2f}, correlation {corr_max:.3f}).")
            + f" Rule: max |z| < {T2_Z_MAX:g} and max correlation < {T2_CORR_UNITS:g}/sqrt(N) = {corr_tol:.3f}.")
    return Decision("T2", f"max |z| = {z_max:.2f} over {t_p} modes x {n_times} times (N = {n_mc}, q_sample + "
                          f"Nyström modes); max off-diagonal mode correlation {corr_max:.3f}",
                    {"z_max": z_max, "corr_max": corr_max, "n_mc": n_mc}, "reproduced" if ok else "not reproduced",
                    note)


@rule("T3")
def t3(*, by_grid: dict) -> Decision:
    """`by_grid`: t_p -> {mc, se, sum_lam, integral} (Monte Carlo E||x||^2 and its s.e., the eigenvalue sum, the
    integral of k(t,t)). Reproduced if every Monte Carlo value is within T3_Z_MAX s.e. of sum lambda_k and the sum
    equals the integral to T3_QUAD_TOL."""
    z = {n: abs(v["mc"] - v["sum_lam"]) / v["se"] for n, v in by_grid.items()}
    quad = max(abs(v["sum_lam"] - v["integral"]) for v in by_grid.values())
    worst = max(z.values())
    ok = worst < T3_Z_MAX and quad < T3_QUAD_TOL
    first = by_grid[min(by_grid, key=int)]
    n0 = min(by_grid, key=int)
    note = ("Identity holds with Nyström (trapezoid) eigenvalues; the Gram-matrix convention gives Tr K = t_p sigma^2 "
            "instead." if ok else f"The Monte Carlo trace differs (max |z| {worst:.2f}) or the quadrature does "
                                  f"({quad:.1e}).") + f" Rule: max |z| < {T3_Z_MAX:g}, |sum - integral| < {T3_QUAD_TOL:g}."
    return Decision("T3", f"E||x||^2 = {first['mc']:.4f} +- {first['se']:.4f} (MC, t_p = {n0}) vs sum lambda_k = "
                          f"{first['sum_lam']:.4f} = int k(t,t) dt; max |z| = {worst:.2f} over t_p in {tuple(by_grid)}",
                    {str(n): {k: float(x) for k, x in d.items()} for n, d in by_grid.items()},
                    "reproduced" if ok else "not reproduced", note)


@rule("T4")
def t4(*, max_rel_diff: float, t_p: int = 16) -> Decision:
    """Reproduced if the spectral form equals h^T K^-1 h and the CM loss's triangular solve to T4_REL_TOL."""
    ok = max_rel_diff < T4_REL_TOL
    note = ("An exact identity on the grid for any quadrature weights; truncating small modes changes the norm of "
            "rough functions." if ok else "The two forms disagree beyond round-off.") + \
        f" Rule: relative difference < {T4_REL_TOL:g}."
    return Decision("T4", f"spectral sum_k h_k^2/lambda_k = h^T K^-1 h to rel. {max_rel_diff:.1e} (t_p = {t_p}, "
                          "untruncated); CM loss (triangular solve) = spectral form to the same precision",
                    {"max_rel_diff": max_rel_diff}, "reproduced" if ok else "not reproduced", note)


@rule("T5")
def t5(*, flat: dict, r_matern: float, t_p: int = 16) -> Decision:
    """`flat`: N -> r_eff of N equal eigenvalues; `r_matern`: r_eff of the Matérn-3/2 (l = 0.3) spectrum on t_p
    points. Reproduced if the flat spectra give N and the decaying one less than T5_SMALL_SHARE of t_p."""
    flat_ok = all(abs(float(r) - float(n)) < T5_FLAT_TOL for n, r in flat.items())
    small = r_matern < T5_SMALL_SHARE * t_p
    ok = flat_ok and small
    note = (f"A fast-decaying spectrum gives a small effective rank ({r_matern:.2f} of {t_p} modes)." if ok else
            ("The flat spectra do not give N." if not flat_ok else
             f"The Matérn spectrum's r_eff {r_matern:.2f} is not small (>= {T5_SMALL_SHARE:g} t_p)."))
    return Decision("T5", f"r_eff = {float(flat[max(flat, key=int)]):.1f} for {max(flat, key=int)} equal "
                          f"eigenvalues; {r_matern:.2f} for Matérn-3/2 l=0.3 (Nyström, t_p={t_p})",
                    {"flat": {str(k): float(v) for k, v in flat.items()}, "matern_t16": r_matern},
                    "reproduced" if ok else "not reproduced",
                    note + f" Rule: r_eff(flat N) = N to {T5_FLAT_TOL:g}, r_eff(Matérn) < {T5_SMALL_SHARE:g} t_p. The "
                    "flat case holds by construction ((N c)^2 / (N c^2) = N); measured are the library's "
                    "effective_rank and the decaying case.")


@rule("T6")
def t6(*, exponents: dict, sizes, eps: float) -> Decision:
    """`exponents`: {'white'|'colored': {'cm', 'h1', 'l2'}} growth exponents in t_p of the excess Cameron-Martin
    norm, the Dirichlet energy and the L^2 energy of h + eps noise. Reproduced if white noise leaves the CM space
    (its CM norm diverges) and colored noise stays in it (bounded); partly if colored noise leaves it too but keeps
    the paths' regularity (bounded Dirichlet energy); not reproduced if white noise does not leave it."""
    w, c = exponents["white"], exponents["colored"]
    white_leaves = w["cm"] > T6_DIVERGES
    colored_inside = abs(c["cm"]) < T6_BOUNDED
    colored_regular = abs(c["h1"]) < T6_BOUNDED
    status = ("reproduced" if white_leaves and colored_inside else
              "partly" if white_leaves and colored_regular else "not reproduced")
    if status == "partly":
        note = ("White per-point noise does leave the Cameron-Martin space (and H^1) as the grid refines; but colored "
                f"noise does not keep samples inside it: its CM norm grows too (~t_p^{c['cm']:.2f}; N(0, C) draws "
                "are a.s. outside H_C). What holds is that colored noise keeps the law equivalent under CM shifts "
                "and the paths H^1 (Dirichlet energy bounded).")
    elif status == "reproduced":
        note = "White noise leaves the Cameron-Martin space; colored noise stays inside it on these grids."
    else:
        note = f"White noise's CM norm does not diverge here (growth {w['cm']:.2f})."
    measured = (f"h + {eps} noise on t_p = {sizes[0]}..{sizes[-1]}: CM norm^2 grows ~ t_p^{w['cm']:.2f} (white) vs "
                f"t_p^{c['cm']:.2f} (colored); Dirichlet energy ~ t_p^{w['h1']:.2f} (white) vs t_p^{c['h1']:.2f} "
                f"(colored{', converges' if colored_regular else ''})")
    return Decision("T6", measured, {"sizes": list(map(int, sizes)), "exponents": exponents}, status,
                    note + f" Rule: diverges = growth > {T6_DIVERGES:g}, bounded = |growth| < {T6_BOUNDED:g}.")


@rule("T7")
def t7(*, t_p, tv_exact, tv_exact_se, kl_exact, tv_model, tv_model_se, excess_model, exp_neg_half_T: float,
       arm: str = "colored+CM", train_tp: int = 16, tv_exact_large=None, tv_exact_large_se=None,
       kl_exact_large=None, tv_model_large=None, tv_model_large_se=None) -> Decision:
    """Theorem 1, TV <= C1 sqrt(L_CM) + C2 e^{-T/2} with C1, C2 independent of the resolution, read with the excess
    CM loss (the loss itself has a positive minimum), T the diffusion time and the DDPM sampler, on Gaussian data
    sampled at the resolutions `t_p` (chapter 06). (i) The exact denoiser has zero excess loss, so its TV must not
    grow with t_p (one C2 = TV e^{T/2} for all grids); (ii) for the arm trained at `train_tp`, the TV above the exact
    denoiser's per sqrt(excess loss) is the C1 each grid needs, and must not grow either.

    The theorem leaves the sampler unspecified, and DDPM has two standard reverse variances: the arguments without
    suffix are with the posterior variance beta_tilde_t, the ``*_large`` ones (optional) with beta_t. Each variance
    is read on its own; the theorem is given the better one. Reproduced if under one of them neither (i) nor (ii)
    grows by more than 2 s.e. from the coarsest to the finest grid, partly if under the better one only one grows,
    not reproduced if both grow under each."""
    root = np.sqrt(np.asarray(excess_model, float))

    def reading(tv_e, se_e, tv_m, se_m):
        tv_e, se_e, tv_m, se_m = (np.asarray(v, float) for v in (tv_e, se_e, tv_m, se_m))
        c1, c1_se = np.clip(tv_m - tv_e, 0, None) / root, np.hypot(se_m, se_e) / root
        return {"tv_e": tv_e, "tv_m": tv_m, "c1": c1, "c1_se": c1_se, "c2": tv_e / exp_neg_half_T,
                "exact_grows": bool(above(tv_e[-1] - tv_e[0], math.hypot(se_e[-1], se_e[0]))),
                "c1_grows": bool(above(c1[-1] - c1[0], math.hypot(c1_se[-1], c1_se[0])))}

    readings = {"beta_tilde": reading(tv_exact, tv_exact_se, tv_model, tv_model_se)}
    if tv_exact_large is not None and tv_model_large is not None:
        readings["beta"] = reading(tv_exact_large, tv_exact_large_se, tv_model_large, tv_model_large_se)
    grows = {k: r["exact_grows"] + r["c1_grows"] for k, r in readings.items()}
    best = min(grows, key=grows.get)
    status = ("reproduced", "partly", "not reproduced")[grows[best]]
    names = {"beta_tilde": "beta_tilde_t", "beta": "beta_t"}
    s = readings["beta_tilde"]
    measured = (f"DDPM-100 on t_p = {t_p[0]}..{t_p[-1]}, reverse variance beta_tilde_t: exact denoiser TV "
                f"{s['tv_e'][0]:.3f} -> {s['tv_e'][-1]:.3f} (KL {kl_exact[0]:.3g} -> {kl_exact[-1]:.3g}); {arm} FNO "
                f"trained at t_p = {train_tp}: TV {s['tv_m'][0]:.3f} -> {s['tv_m'][-1]:.3f}, C1 = (TV - TV_exact)/"
                f"sqrt(excess) {s['c1'][0]:.2f} -> {s['c1'][-1]:.2f}")
    if "beta" in readings:
        b = readings["beta"]
        measured += (f"; reverse variance beta_t: exact TV {b['tv_e'][0]:.3f} -> {b['tv_e'][-1]:.3f} (KL "
                     f"{kl_exact_large[0]:.3g} -> {kl_exact_large[-1]:.3g}), {arm} TV {b['tv_m'][0]:.3f} -> "
                     f"{b['tv_m'][-1]:.3f}, C1 {b['c1'][0]:.2f} -> {b['c1'][-1]:.2f}")

    def says(k):
        r = readings[k]
        exact = (f"the exact denoiser's TV grows with the resolution (C2 would grow from {r['c2'][0]:.0f} to "
                 f"{r['c2'][-1]:.0f})" if r["exact_grows"] else "the exact denoiser's TV does not grow beyond 2 s.e.")
        learned = ("the learned part of the TV per sqrt(excess loss) grows" if r["c1_grows"] else
                   "the learned part per sqrt(excess loss) does not grow beyond 2 s.e.")
        return f"with {names[k]}, {exact} and {learned}"

    note = ("Theorem 1 overloads T (the horizon of H = L^2([0, T]) and the diffusion time) and leaves C1, C2 and the "
            f"sampler unspecified; read here with T the diffusion time (e^{{-T/2}} = {exp_neg_half_T:.1e}), the excess "
            "CM loss and the DDPM sampler with each of its two standard reverse variances: "
            + "; ".join(says(k) for k in readings) + "."
            + (" The exact denoiser's growth is the cost of the posterior variance beta_tilde_t, not of DDPM or of "
               "the theorem: with beta_t, the exact reverse variance of a mode whose data equal the noise, it is gone."
               if "beta" in readings and readings["beta_tilde"]["exact_grows"] and not readings["beta"]["exact_grows"]
               else "")
            + f" Rule: the better variance decides ({names[best]} here).")
    value = {"t_p": [int(n) for n in t_p], "kl_exact": [float(v) for v in kl_exact],
             "excess_model": [float(v) for v in excess_model], "arm": arm, "train_tp": train_tp, "decided_by": best,
             **{f"{k}_{q}": (v.tolist() if hasattr(v, "tolist") else v) for k, r in readings.items()
                for q, v in r.items()}}
    if kl_exact_large is not None:
        value["kl_exact_large"] = [float(v) for v in kl_exact_large]
    return Decision("T7", measured, value, status, note)


@rule("T8")
def t8(*, max_abs_zero: float, min_abs_perturbed: float) -> Decision:
    """Reproduced if R_fwd vanishes (< T8_ZERO) on closed-form OU expectations and not (> T8_PERTURBED) on
    perturbed functions."""
    ok = max_abs_zero < T8_ZERO and min_abs_perturbed > T8_PERTURBED
    note = ("The identity holds (float64, autodiff, exact trace). The paper then applies the operator to a loosely "
            "defined u-hat = E[int eta_theta | X_s]; for a denoiser the consistent condition is the reverse-time "
            "equation of this chapter." if ok else "The residual does not separate solutions from perturbed "
                                                   "functions.") + \
        f" Rule: |R| < {T8_ZERO:g} on solutions, > {T8_PERTURBED:g} on perturbed u."
    return Decision("T8", f"R_fwd = {max_abs_zero:.1e} on closed-form OU expectations (linear, quadratic); >= "
                          f"{min_abs_perturbed:.2g} on perturbed u",
                    {"max_abs_zero": max_abs_zero, "min_abs_perturbed": min_abs_perturbed},
                    "reproduced" if ok else "not reproduced", note)


# ------------------------------------------------------------------------------------------ P14, M1
def convention_matches(conventions: dict) -> tuple[dict, dict]:
    """For each paper value of `SPECTRAL_PAPER`, the conventions that round to it and the two closest.

    `conventions`: (grid, kernel) -> {'tr_nys', 'r_nys', 'tr_gram', 'r_gram'}. A candidate is named
    ``'<grid> | <kernel> | Nystrom|Gram'``."""
    def candidates(kind):
        return {f"{g} | {k} | {'Nystrom' if q.endswith('nys') else 'Gram'}": float(v)
                for (g, k), r in conventions.items() for q, v in r.items() if q.startswith(kind + "_")}

    matches, closest = {}, {}
    for c, (target, tol, kind) in SPECTRAL_PAPER.items():
        cands = candidates(kind)
        matches[c] = [n for n, v in cands.items() if abs(v - target) < tol]
        closest[c] = sorted(cands.items(), key=lambda kv: abs(kv[1] - target))[:2]
    return matches, closest


@rule("P14")
def p14(*, conventions: dict) -> Decision:
    """Reproduced if one convention (grid, kernel, eigenvalue convention) gives both the trace 2.8 and r_eff 4;
    partly if either value is matched by some convention; not reproduced if neither."""
    matches, closest = convention_matches(conventions)
    tr, r = set(matches["P14 trace"]), set(matches["P14 r_eff"])
    status = "reproduced" if tr & r else "partly" if tr or r else "not reproduced"
    p, s = conventions[(PROJECT_GRID, "PushT")], conventions[("seconds, 0.1 i", "PushT")]
    note = ("The trace is sigma^2 x interval length (Nyström) or t_p sigma^2 (Gram)"
            + (", so no tested grid gives 2.8 with sigma^2 = 1" if not tr else "")
            + "; conventions that round to the paper's values -- " + "; ".join(
                f"{c}: {', '.join(m) or 'none (closest ' + closest[c][0][0] + f' = {closest[c][0][1]:.2f})'}"
                for c, m in matches.items())
            + ". Rule: reproduced if one convention gives both values, partly if one value matches.")
    measured = (f"[0,1]: Tr = {p['tr_nys']:.2f} (Nyström) / {p['tr_gram']:.0f} (Gram), r_eff = {p['r_nys']:.2f} / "
                f"{p['r_gram']:.2f}; 10 Hz grid in seconds: Tr = {s['tr_nys']:.2f} / {s['tr_gram']:.0f}, r_eff = "
                f"{s['r_nys']:.2f} / {s['r_gram']:.2f}")
    return Decision("P14", measured, {"conventions": {f"{g} | {k}": v for (g, k), v in conventions.items()},
                                      "matches": matches}, status, note)


@rule("M1")
def m1(*, conventions: dict, stations: int = 6) -> Decision:
    """Reproduced if the project's convention (t_i = i/(t_p - 1) on [0,1]) of the CONWIP kernel rounds to 2.9;
    partly if another tested CONWIP convention does; not reproduced otherwise."""
    matches, _ = convention_matches(conventions)
    conwip = [m for m in matches["M1 r_eff"] if "CONWIP" in m]
    project = [m for m in conwip if m.startswith(PROJECT_GRID)]
    status = "reproduced" if project else "partly" if conwip else "not reproduced"
    q, p = conventions[(PROJECT_GRID, "CONWIP")], conventions[(PROJECT_GRID, "PushT")]
    pushtlike = [m for m in matches["M1 r_eff"] if "PushT" in m]
    note = ("CONWIP-kernel conventions that round to 2.9: " + (", ".join(conwip) or "none")
            + (f"; 2.9 is what the l = 0.3 (PushT) kernel gives ({', '.join(pushtlike)})" if pushtlike else "")
            + (". A shorter length scale gives more modes, so the paper's ordering (M1 below P14) is reversed."
               if q["r_nys"] > p["r_nys"] else ".")
            + " Rule: reproduced if this project's grid rounds to 2.9, partly if another grid does.")
    return Decision("M1", f"r_eff = {q['r_nys']:.2f} (Nyström) / {q['r_gram']:.2f} (Gram) on [0,1], H = 16, "
                          f"l = 0.25 (x{stations} with {stations} independent station channels)",
                    {"nystrom": q["r_nys"], "gram": q["r_gram"], "matches": conwip}, status, note)
