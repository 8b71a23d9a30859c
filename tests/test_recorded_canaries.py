"""Every recorded experiment under results/ still belongs to today's code: current, or verified by its canary.

A failure names the experiment, the canary stage that no longer reproduces and the changed modules in its import
closure: re-run that experiment (its recording command) or, if the change was meant to keep behaviour, find out
why it did not.
"""
import pytest

from bkediff_minimal.experiments import canary
from bkediff_minimal.paths import repo_root


@pytest.mark.parametrize("name", sorted(canary.RECORDED))
def test_recorded_experiment_is_current_or_verified(name, monkeypatch):
    monkeypatch.setenv("BKEDIFF_RESULTS", str(repo_root() / "results"))  # the committed records, not the test's
    r = canary.check(name)
    assert r["status"] in canary.OK_STATUSES, f"{name}: {r['status']}: {r['detail']}"
