"""The choice lists the CLI offers, in a module that imports nothing: the planners' own package
imports cvxpy (seconds), and ``occlugrasp plan --help`` should not wait for it."""

from __future__ import annotations

__all__ = ["BOX_METHODS", "METHODS"]

METHODS = ("optimize", "sample")
"""Exploration planners: trajectory optimization (the paper's) and sampling (its baseline)."""

BOX_METHODS = ("upright", "minimal", "pca")
"""How a cluster's oriented box is fitted (frontiers)."""
