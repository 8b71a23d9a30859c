"""The canary of the recorded PushT study in an edited copy of the checkout: a moved function keeps the record
verified, a changed loss constant or residual coefficient makes it stale and names the module (its own file so
that the parallel unit tests can run it beside the other provenance tests)."""
from __future__ import annotations

import json

from checkout_copies import copy_checkout, edit, run_in

# ------------------------------------------------------------------------------------------ canaries
CHECK = """
    import json
    from bkediff_minimal.experiments.canary import check
    print(json.dumps(check("pusht")))
"""


def test_moved_function_leaves_the_study_verified_and_a_loss_constant_makes_it_stale(tmp_path):
    moved = copy_checkout(tmp_path / "moved", results=True)
    diag = moved / "bkediff_minimal" / "pusht" / "diagnostics.py"
    text = diag.read_text()
    start = text.index("def call_steps(")
    end = text.index("def call_inputs(")
    (moved / "bkediff_minimal" / "pusht" / "calls.py").write_text(
        '"""Policy-call steps of a rollout."""\nimport numpy as np\n\n\n' + text[start:end].rstrip() + "\n")
    diag.write_text(text[:start] + text[end:])
    edit(diag, "from ..diffusion import q_sample", "from ..diffusion import q_sample\nfrom .calls import call_steps")
    r = json.loads(run_in(moved, CHECK))
    # bit for bit on the recording machine, within the measured tolerance on another processor
    assert r["status"] == ("verified" if r["same_machine"] else "verified (within tolerance)"), r
    assert "bkediff_minimal.pusht.calls" in r["changed"] and "bkediff_minimal.pusht.diagnostics" in r["changed"]

    changed = copy_checkout(tmp_path / "changed", results=True)
    losses = changed / "bkediff_minimal" / "losses.py"
    edit(losses, ".mean()", ".mean() * 1.01")
    r = json.loads(run_in(changed, CHECK))
    assert r["status"] == "stale" and r["stage"] == "train" and "bkediff_minimal.losses" in r["suspects"], r
    # against a canary recorded from this very tree, the one changed module is named alone
    edit(losses, ".mean() * 1.01", ".mean()")
    run_in(changed, 'from bkediff_minimal.experiments.canary import record; record("pusht")')
    assert json.loads(run_in(changed, CHECK))["status"] == "current"
    edit(losses, ".mean()", ".mean() * 1.01")
    r = json.loads(run_in(changed, CHECK))
    assert r["status"] == "stale" and r["suspects"] == ["bkediff_minimal.losses"], r
    # the residual (the trace term of the reverse-time residual): only the residual stage breaks
    edit(losses, ".mean() * 1.01", ".mean()")
    edit(changed / "bkediff_minimal" / "residual.py", "R = d_s - drift - 0.5 * tr", "R = d_s - drift - 0.49 * tr")
    r = json.loads(run_in(changed, CHECK))
    assert r["status"] == "stale" and r["stage"] == "residual", r
    assert r["suspects"] == ["bkediff_minimal.residual"], r


