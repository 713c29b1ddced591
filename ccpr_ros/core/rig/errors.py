# Copyright 2026 The ccpr_ros authors. Licensed under the Apache License, Version 2.0.
"""Exceptions of the CCPR core. Every message names the offending value and what is valid."""

from __future__ import annotations


class CcprError(Exception):
    """Base class of every error the core raises on purpose."""


class ConfigError(CcprError, ValueError):
    """A configuration key is missing, unknown, of the wrong type or out of range."""


class WorkspaceError(CcprError, ValueError):
    """A carrier position lies outside the usable workspace."""


class InfeasibleError(CcprError, ValueError):
    """No rope tension distribution within the tension bounds balances the required force."""


class ScenarioError(CcprError, ValueError):
    """A scenario file or a ``--set`` override is invalid."""


class DriveError(CcprError):
    """A motor drive or the CAN bus misbehaved."""


class DriveTimeoutError(DriveError):
    """A drive did not answer (boot-up, SDO, heartbeat) within its deadline."""


class DriveFaultError(DriveError):
    """A drive reported a fault (statusword fault bit, EMCY) or the bus failed."""


class ClusterError(CcprError):
    """A Dask cluster could not be started or reached, or is not installed."""
