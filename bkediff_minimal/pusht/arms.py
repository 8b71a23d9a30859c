"""The arms of the PushT experiments, declared once.

An arm is one way of training the same policy: a forward noise law (white, or colored by the Cholesky factor of
the Matérn Gram matrix, the paper's first substitution, eq. (2)), a loss (the MSE, the Cameron-Martin loss
(eq. (3)) or the mixed loss with weight α on its Cameron-Martin term, eq. (4)), and the network's
parameterization (``eta``: it predicts the colored draw, the paper's literal method; ``xi``: it predicts the white
draw ξ and eta_hat = L ξ_hat). The observation kind (state or images, `kinds.OBSERVATIONS`) is not part of the
name: the same arm runs on either, and the study (`study_plan.EXPERIMENTS`) says which.

Names are ``<noise>-<loss>[<alpha>][-xi]``: ``white-mse`` (DDPM, the baseline), ``colored-mse``, ``colored-cm``,
``colored-cm-xi``, ``colored-mixed0.5``. Units, weight files, tables, plots and the command line spell arms this
way; every list of arms (the standard ones, the shipped weights, the canaries' arms, the study plans, the α sweep)
and every arm colour derives from `ARMS` here. Adding an arm is one entry of `ARMS` (and its test).

Loads without torch.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

NOISES = ("white", "colored")
LOSSES = ("mse", "cm", "mixed")
PREDICTIONS = ("eta", "xi")
MIXED_ALPHAS = (0.15, 0.25, 0.5, 0.75, 0.85)  # the α sweep of the mixed loss (P9)
_NAME = re.compile(r"^(white|colored)-(mse|cm|mixed)([0-9]*\.?[0-9]+)?(-xi)?$")
_OTHER_COLOUR = "#7f7f7f"


@dataclass(frozen=True)
class Arm:
    """One arm: noise law x loss x α x parameterization (see the module's docstring)."""

    noise: str
    loss: str
    alpha: float  # weight of the Cameron-Martin term: 0 for the MSE, 1 for the CM loss
    prediction: str = "eta"
    colour: str = _OTHER_COLOUR  # in every figure of the study

    @property
    def name(self) -> str:
        a = f"{self.alpha:g}" if self.loss == "mixed" else ""
        return f"{self.noise}-{self.loss}{a}{'-xi' if self.prediction == 'xi' else ''}"

    def fields(self) -> dict:
        """What a training run takes from the arm: ``dict(noise, loss, alpha, prediction)``."""
        return dict(noise=self.noise, loss=self.loss, alpha=self.alpha, prediction=self.prediction)


def _arm(noise: str, loss: str, colour: str, alpha: float | None = None, prediction: str = "eta") -> Arm:
    return Arm(noise, loss, {"mse": 0.0, "cm": 1.0}.get(loss, alpha), prediction, colour)


WHITE_MSE = _arm("white", "mse", "#1f77b4")
COLORED_MSE = _arm("colored", "mse", "#2ca02c")
COLORED_CM = _arm("colored", "cm", "#d62728")
COLORED_CM_XI = _arm("colored", "cm", "#9467bd", prediction="xi")
_MIXED_COLOURS = ("#8c564b", "#e377c2", "#ff7f0e", "#bcbd22", "#17becf")
MIXED = {a: _arm("colored", "mixed", c, alpha=a) for a, c in zip(MIXED_ALPHAS, _MIXED_COLOURS)}

# the registry: every named arm, in the order tables and plots list them
ARMS: dict[str, Arm] = {a.name: a for a in (WHITE_MSE, COLORED_MSE, COLORED_CM, COLORED_CM_XI, *MIXED.values())}

# Lists that name arms by their role, all taken from the registry.
BASELINE = WHITE_MSE.name  # the reference every paired difference is taken against
HEADLINE = (WHITE_MSE.name, COLORED_CM.name)  #: the paper's comparison (P12), three seeds where a study can
STANDARD_ARMS = (WHITE_MSE.name, COLORED_MSE.name, COLORED_CM.name, *(MIXED[a].name for a in (0.25, 0.5, 0.75)))
SHIPPED_ARMS = (WHITE_MSE.name, COLORED_MSE.name, COLORED_CM_XI.name, COLORED_CM.name)  # results/pusht/weights/
CANARY_ARMS = (WHITE_MSE.name, COLORED_CM.name, COLORED_CM_XI.name, MIXED[0.5].name)
# α -> the colored arm with that weight on its Cameron-Martin term (0 is the colored MSE, 1 the CM loss)
ALPHA_ARMS = {0.0: COLORED_MSE.name, **{a: m.name for a, m in MIXED.items()}, 1.0: COLORED_CM.name}


def parse_arm(arm: str, alpha: float = 0.5) -> dict:
    """``'colored-mixed0.25'`` -> ``{'noise': 'colored', 'loss': 'mixed', 'alpha': 0.25, 'prediction': 'eta'}``.

    Any name of the grammar parses (``colored-mixed0.3`` too, with `alpha` for a bare ``colored-mixed``); a
    ``-xi`` suffix selects the white-output parameterization eta_hat = L ξ_hat (`PolicySpec.prediction`)."""
    return arm_of(arm, alpha).fields()


def arm_of(arm: str, alpha: float = 0.5) -> Arm:
    """The `Arm` a name spells: the registry's entry, or a new one of the same grammar (grey in plots)."""
    name = str(arm).strip()
    if name in ARMS:
        return ARMS[name]
    m = _NAME.match(name)
    if not m:
        raise ValueError(f"arm={arm!r} is not '<noise>-<loss>' with noise in {{white, colored}} and loss in "
                         "{mse, cm, mixed, mixed<alpha>}, optionally '-xi', e.g. 'white-mse', 'colored-cm', "
                         "'colored-mixed0.25', 'colored-cm-xi'")
    noise, loss, a, xi = m.groups()
    if a is not None and loss != "mixed":
        raise ValueError(f"arm={arm!r}: only the mixed loss takes an alpha suffix")
    alpha = float(a) if a is not None else float(alpha)
    if loss == "mixed" and not 0.0 <= alpha <= 1.0:
        raise ValueError(f"arm={arm!r}: alpha must lie in [0, 1], got {alpha}")
    return _arm(noise, loss, _OTHER_COLOUR, alpha=alpha, prediction="xi" if xi else "eta")


def colour(arm: str) -> str:
    """The arm's colour in figures (grey for an arm outside the registry)."""
    return ARMS[arm].colour if arm in ARMS else _OTHER_COLOUR


def units(*pairs: tuple[Arm, int]) -> tuple[str, ...]:
    """``units((WHITE_MSE, 0), (COLORED_CM, 1))`` -> ``('white-mse:0', 'colored-cm:1')``: a study plan."""
    return tuple(f"{a.name}:{int(s)}" for a, s in pairs)
