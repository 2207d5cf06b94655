"""How the studies' tables and pages write numbers (one place, so a report's Markdown and its page agree)."""

from __future__ import annotations


def format_steps(n: float | int) -> str:
    """200,000,000 -> '200M', 40,960 -> '41k'."""
    n = float(n)
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.3g}{unit}"
    return f"{n:.0f}"
