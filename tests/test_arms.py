"""The arms of the PushT experiments are declared once (`pusht.arms.ARMS`); every list and colour derives from it."""
import pytest

from bkediff_minimal.pusht import arms, study_plan
from bkediff_minimal.pusht.train import PolicyTrainConfig


def test_every_registered_arm_parses_back_to_itself():
    for name, arm in arms.ARMS.items():
        assert arms.arm_of(name) is arm and arms.parse_arm(name) == arm.fields()
        assert arms.arm_of(f" {name} ").name == name


def test_the_grammar_parses_arms_outside_the_registry():
    assert arms.parse_arm("colored-mixed0.3") == dict(noise="colored", loss="mixed", alpha=0.3, prediction="eta")
    assert arms.parse_arm("colored-mixed", alpha=0.6)["alpha"] == 0.6
    assert arms.parse_arm("white-cm-xi") == dict(noise="white", loss="cm", alpha=1.0, prediction="xi")
    assert arms.colour("colored-mixed0.3") == arms.colour("no-such-arm") != arms.colour(arms.BASELINE)
    for bad in ("colored", "colored-cm0.5", "colored-mixed1.5", "red-mse", "colored-cm-x"):
        with pytest.raises(ValueError, match="arm="):
            arms.parse_arm(bad)


def test_lists_and_plans_name_registered_arms_only():
    listed = (*arms.STANDARD_ARMS, *arms.SHIPPED_ARMS, *arms.CANARY_ARMS, *arms.HEADLINE, *arms.ALPHA_ARMS.values())
    assert set(listed) <= set(arms.ARMS)
    for plan in (study_plan.FULL_PLAN, study_plan.PAPER_PLAN, study_plan.VISION_PLAN, study_plan.HEADLINE_PLAN):
        assert {study_plan.parse_unit(u)[0] for u in plan} <= set(arms.ARMS)
    assert len({a.colour for a in arms.ARMS.values()}) == len(arms.ARMS)  # figures tell every arm apart
    # the alpha sweep runs from the colored MSE (alpha 0) to the colored CM loss (alpha 1)
    assert {arms.ARMS[n].alpha for n in arms.ALPHA_ARMS.values()} == set(arms.ALPHA_ARMS)


def test_a_training_config_takes_noise_loss_and_prediction_from_its_arm():
    cfg = PolicyTrainConfig.for_profile("ci", arm=arms.COLORED_CM_XI.name)
    assert cfg.arm_spec == arms.COLORED_CM_XI.fields()
    assert PolicyTrainConfig().arm == arms.BASELINE
