"""(stub)"""
from __future__ import annotations
from typing import Any


class Fallback(Exception):
    pass


def plan_pieces(plan: Any, bag: Any) -> Any:
    return None


def run_parallel(*a: Any) -> Any:
    raise Fallback
