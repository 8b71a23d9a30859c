"""The manufacturing domain: a six-station CONWIP line (SimPy), LP shadow prices, WIP forecasting datasets and
forecasters, and the residual bottleneck detector (the paper's Appendix, "Manufacturing Flow Prediction")."""
from .line import JobRecords, LineConfig, LineTrace, simulate_line

__all__ = ["LineConfig", "LineTrace", "JobRecords", "simulate_line"]
