"""The policy package's exception hierarchy: every message names the bad value and where it came from."""

from __future__ import annotations


class PolicyError(Exception):
    """Base class of everything the policy runtime refuses."""


class PolicyLoadError(PolicyError):
    """A policy file is missing, corrupt, of the wrong shape, or not the file the config named (sha256)."""


class PolicyHashError(PolicyLoadError):
    """The configured sha256 is not 64 hex digits, or the file's digest is not the configured one."""


class ObservationError(PolicyError):
    """An observation cannot be fed to the policy: a NaN or infinite value, missing rays, a bad length."""


class PolicyOutputError(PolicyError):
    """The policy produced a non-finite action (the safety response is to hold position)."""
