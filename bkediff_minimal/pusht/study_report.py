"""The PushT study's report, one import for the chapters: the statistics of a study (`study_stats`), the readings
of its claims (`study_claims`), the recorded study (`study_record`), the live study (`live_study`) and the action
jerk (`jerk`). The library imports those modules directly.
"""
from __future__ import annotations

from .jerk import action_jerk
from .live_study import live_study
from .study_claims import claims, val_loss_readings
from .study_record import load_recorded, missing_units, record, record_claims, recorded_study, rederive_recorded_claims
from .study_stats import (
    ALPHA_ARMS,
    CM_ARM,
    CM_XI_ARM,
    FAILURES,
    MSE_ARM,
    ZERO_ALPHA_ARM,
    arm_difference,
    arm_metric,
    arm_order,
    arm_table,
    arm_units,
    collect,
    failed_episodes,
    failure_auroc,
    format_arm_table,
    unit_arrays,
)

__all__ = ["ALPHA_ARMS", "CM_ARM", "CM_XI_ARM", "FAILURES", "MSE_ARM", "ZERO_ALPHA_ARM", "action_jerk",
           "arm_difference", "arm_metric", "arm_order", "arm_table", "arm_units", "claims", "collect",
           "failed_episodes", "failure_auroc", "format_arm_table", "live_study", "load_recorded", "missing_units",
           "record", "record_claims", "recorded_study", "rederive_recorded_claims", "unit_arrays",
           "val_loss_readings"]
