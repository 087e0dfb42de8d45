"""The one error of the object pipeline: a mesh or request that cannot become an object model."""

from __future__ import annotations

__all__ = ["ObjectInputError"]


class ObjectInputError(ValueError):
    """Bad input to ``posegrasp objects add`` (the message names the problem); nothing is written."""
