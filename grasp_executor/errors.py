"""The executor's attempt failure, shared by the node and the pick logic."""

from __future__ import annotations

__all__ = ["ExecutionError"]


class ExecutionError(RuntimeError):
    """An attempt failed; ``failure_class`` says how (missed, slipped, unreachable, ...)."""

    def __init__(self, failure_class: str, reason: str):
        super().__init__(f"{failure_class}: {reason}")
        self.failure_class, self.reason = failure_class, reason
