"""Exceptions the library raises for bad input. Each message names the thing that is wrong."""

from __future__ import annotations


class LyapunovPolicyError(Exception):
    """Base class: every error the library raises on purpose derives from it."""


class SceneError(LyapunovPolicyError, ValueError):
    """A scene file or scene description is malformed (names the file, key and problem)."""


class GeometryError(LyapunovPolicyError, ValueError):
    """A convex hull is degenerate or not convex, or a geometric query has bad input."""


class DatasetError(LyapunovPolicyError, ValueError):
    """A demonstrations dataset is malformed (shapes, non-finite values, bad metadata)."""


class ModelFileError(LyapunovPolicyError, ValueError):
    """A policy file is corrupt, of an unknown kind, or does not match what it is used with."""


class TrainingError(LyapunovPolicyError, RuntimeError):
    """Training cannot proceed (e.g. the loss became non-finite)."""


class MetricsError(LyapunovPolicyError, ValueError):
    """A metric got inputs it cannot compare (wrong shapes, empty or non-finite trajectories)."""
