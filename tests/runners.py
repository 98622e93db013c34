"""Stand-in runners of :class:`planner.analyses.runner.PlanMany` for the tests.

:class:`ListRunner` turns a list-in, list-out plan function (a synthetic planner whose answers
are known exactly, or the real planner called in this process) into the protocol, so that the
analyses are exercised without worker processes; its replies all come when the call returns.
"""
from __future__ import annotations

from typing import Any, Callable, Iterator, Sequence


class ListRunner:
    """``plan(list of requests) -> list of replies`` as a PlanMany; ``calls`` counts the requests
    of each call."""

    def __init__(self, plan: Callable[[list], list]):
        self.plan = plan
        self.calls: list[int] = []

    def __call__(self, requests: Sequence[Any]) -> Iterator[tuple[int, dict[str, Any]]]:
        self.calls.append(len(requests))
        return enumerate(self.plan(list(requests)))

    def stop(self) -> list[tuple[int, dict[str, Any]]]:
        return []
