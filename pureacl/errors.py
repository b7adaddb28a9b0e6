"""The one error model of PureACL, fusion and the service: every deliberate failure is a :class:`PureACLError`.

Catch the specific class, never ``Exception``: a bug must stay a bug. The service's wire errors
(:class:`service.protocol.ServiceError` and its ``ErrorCode``) build on this base. This module imports
nothing, so any layer can use it.
"""

from __future__ import annotations

__all__ = ["PureACLError", "ConfigError", "MapCoverageError"]


class PureACLError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(PureACLError, ValueError):
    """An unknown or misspelt config key (the message names its dotted path), a bad value, a malformed override."""


class MapCoverageError(PureACLError, LookupError):
    """The requested area needs map imagery (tiles, raster pixels) that the source does not have."""
