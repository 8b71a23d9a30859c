"""The rank statistics the PushT claims use: the tie-aware AUROC (`pusht.diagnostics.auroc`) and Spearman's rho of
rule P7, against their definitions on data with ties."""
import itertools

import numpy as np
from scipy.stats import mannwhitneyu

from bkediff_minimal.claims.pusht import _spearman
from bkediff_minimal.pusht.diagnostics import auroc


def test_auroc_is_the_pair_probability_with_ties_one_half():
    rng = np.random.default_rng(0)
    for _ in range(50):
        s = np.round(rng.normal(size=25), 1)  # many ties
        y = rng.random(25) < 0.4
        if y.all() or not y.any():
            continue
        pairs = [1.0 if a > b else 0.5 if a == b else 0.0 for a, b in itertools.product(s[y], s[~y])]
        assert abs(auroc(s, y) - np.mean(pairs)) < 1e-12
        assert abs(auroc(s, y) - mannwhitneyu(s[y], s[~y]).statistic / (y.sum() * (~y).sum())) < 1e-12
    assert np.isnan(auroc([1.0, 2.0], [True, True]))


def test_spearman_counts_ties():
    x, y = [0.0, 0.15, 0.25, 0.5, 1.0], [0.3, 0.2, 0.2, 0.1, 0.05]  # a tie in y: not a perfect -1
    rx, ry = np.array([1, 2, 3, 4, 5.0]), np.array([5, 3.5, 3.5, 2, 1.0])  # average ranks
    assert abs(_spearman(x, y) - np.corrcoef(rx, ry)[0, 1]) < 1e-12
    assert _spearman(x, y) > -1 and abs(_spearman(x, [5, 4, 3, 2, 1]) + 1) < 1e-12
    assert np.isnan(_spearman([1.0], [2.0]))
