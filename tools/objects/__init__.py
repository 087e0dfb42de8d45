"""Bring a mesh: the pipeline behind ``posegrasp objects add/list/check`` (see
:mod:`tools.objects.pipeline` for the steps and :mod:`tools.objects.catalog` for list/check)."""

from tools.objects.errors import ObjectInputError
from tools.objects.pipeline import add_object, prepare_object, write_object
from tools.objects.types import AddOptions, AddResult, PreparedObject

__all__ = [
    "AddOptions",
    "AddResult",
    "ObjectInputError",
    "PreparedObject",
    "add_object",
    "prepare_object",
    "write_object",
]
