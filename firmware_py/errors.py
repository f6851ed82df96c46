"""The firmware layer's exception tree and the function blocks' error ids.

Exceptions belong to construction (a bad configuration, a bad table file);
inside ``cycle()`` a problem becomes a ``TunerError`` id on the output record.
"""

from __future__ import annotations

from enum import IntEnum


class FirmwareError(Exception):
    """Root of every exception raised by firmware_py (construction time only)."""


class ConfigError(FirmwareError, ValueError):
    """A configuration or parameter value is out of its documented range."""


class TableError(FirmwareError, ValueError):
    """A stiffness table file is malformed (the message names the file and the row)."""


class TunerError(IntEnum):
    """Error ids of the tuner (``TunerOut.error_id`` and ``Decision.error_id``).

    NONE               no error.
    NONFINITE_WINDOW   the evaluated window held a NaN or an infinity (or a metric
                       overflowed); the decision is hold, no parameter changes.
    SAMPLES_REJECTED   ``max_consecutive_rejects`` samples in a row were non-finite or
                       beyond the plausibility limits: the signal source is broken.
    APPLY_TIMEOUT      the caller did not acknowledge (``applied``) a new parameter
                       set within ``apply_timeout_s``.
    """

    NONE = 0
    NONFINITE_WINDOW = 1
    SAMPLES_REJECTED = 2
    APPLY_TIMEOUT = 3
