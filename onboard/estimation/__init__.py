"""State estimators (JDP, Kalman) and the multi-input observer of thesis chapter 3."""
from onboard.estimation.base import EstimatorConfig, StateEstimator, make_estimator
from onboard.estimation.observer import InputObserver

__all__ = ["EstimatorConfig", "StateEstimator", "make_estimator", "InputObserver"]
