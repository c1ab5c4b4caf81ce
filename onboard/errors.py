"""Exceptions the onboard code raises for bad input (files, config, models)."""
from __future__ import annotations


class V2C2VError(Exception):
    """Base of every error this project raises on bad input."""


class ConfigError(V2C2VError, ValueError):
    """A configuration or parameter file is missing, malformed or non-physical.

    The message always names the file (where there is one) and the offending key.
    """


class ObservabilityError(V2C2VError, ValueError):
    """The declared sensor set leaves the estimator's model unobservable."""


class LogFormatError(V2C2VError, ValueError):
    """A log file cannot be read."""
