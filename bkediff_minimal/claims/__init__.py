"""The claim rules: one registered function per claim id of ``claims.md``, grouped by part of the paper.

* `claims.theory`: T1-T8, and the spectral P14 and M1 (chapters 01-05);
* `claims.pusht`: P1-P13, P15, P16 (chapters 11-12 and the recorded PushT study);
* `claims.manufacturing`: M2-M16 (chapters 20-23).

A rule takes what was measured (keyword arguments) and returns a `Decision`: the measured text, the raw value, the
status (one of `STATUSES`), a note computed from the numbers, and, where the status holds by construction, why.
Thresholds are constants of the rule's module; two measurements differ only beyond two standard errors
(`claims.stats`). A chapter records a claim in one line::

    from bkediff_minimal import claims
    claims.record("T2", z_max=z_max, corr_max=corr_max, t_p=cfg.t_p, n_times=4, n_mc=cfg.n_mc,
                  seeds=[cfg.seed], experiment="03_ou_modes")

`web.claims_run` is the command that recomputes every chapter's claims without building the book
(``python -m bkediff_minimal claims --profile ci|book [--record]``).
"""
from .records import STATUSES, Claim, claim, load_claims, write_record
from .registry import RULES, Decision, all_rules, decide, record, record_decisions, rule, rule_for

__all__ = ["STATUSES", "Claim", "claim", "load_claims", "write_record", "RULES", "Decision", "all_rules", "decide",
           "record", "record_decisions", "rule", "rule_for"]
