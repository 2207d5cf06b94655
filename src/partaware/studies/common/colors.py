"""One colour per method, the same in every figure of the package.

A figure that coloured its lines by position in its own legend (matplotlib's colour cycle) gave a method one
colour in a figure of four methods and another in a figure of two; readers match lines across figures by
colour, so every figure asks here instead. The bonuses this package ships have fixed colours; any other name
(a user's bonus, a study's variant such as ``part-rnd n=3``, the report's ``part-rnd (code_n=3)``) gets a
spare colour, by its place in the sorted list of such names of the figure set it is drawn in: pass the whole
set's names (as ``report`` does for all its figures) and they agree across that set too.
"""

from __future__ import annotations

from collections.abc import Iterable

#: The shipped bonuses (bonus registry names) and ``rainbow`` (Rainbow without a bonus) -> colour
#: (matplotlib's tab10 and one of tab20b, so they read on white and print apart in gray scale well enough);
#: the paper's two methods get the two most distinct.
METHOD_COLORS: dict[str, str] = {
    "rnd": "#1f77b4",  # blue: PPO+RND, the paper's baseline
    "part-rnd": "#d62728",  # red: the paper's method
    "soft-rnd": "#ff7f0e",
    "feature-rnd": "#2ca02c",
    "fixed-feature-rnd": "#9467bd",
    "icm": "#8c564b",
    "oracle-rnd": "#e377c2",
    "none": "#7f7f7f",
    "rainbow": "#e7ba52",  # gold: Rainbow without a bonus (the paper's Rainbow+epsilon-greedy row)
}
#: Colours for names without one of their own, handed out in order; none repeats a fixed colour.
SPARE_COLORS: tuple[str, ...] = (
    "#17becf",
    "#bcbd22",
    "#393b79",
    "#ad494a",
    "#637939",
    "#8c6d31",
    "#7b4173",
    "#3182bd",
    "#e6550d",
    "#31a354",
)


def method_colors(methods: Iterable[str]) -> dict[str, str]:
    """Each method's colour: its fixed one (:data:`METHOD_COLORS`) where it has one; the others, sorted by
    name, take the spare colours in turn (cycling past the last; a set with more than ten other names
    repeats a colour)."""
    names = list(dict.fromkeys(methods))
    colors = {m: METHOD_COLORS[m] for m in names if m in METHOD_COLORS}
    others = sorted(m for m in names if m not in METHOD_COLORS)
    colors.update({m: SPARE_COLORS[i % len(SPARE_COLORS)] for i, m in enumerate(others)})
    return colors


def method_color(method: str) -> str:
    """One method's colour drawn alone (a fixed colour, or the first spare one)."""
    return method_colors([method])[method]
