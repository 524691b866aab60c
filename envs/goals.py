"""Goals for the place bin: demonstrated layouts and a database of previously seen states.

A **layout** is a list of :class:`GoalObject` ``(name, x, y, theta)`` in the place bin's frame
(metres, radians, :mod:`torchrl_pp.geometry`). The env demonstrates it the way a person
would: the objects are set down flat at those poses in the place bin (``x, y``: the origin, on
the face an object rests on upright) and left resting as they would (a screw tilts onto its head
and tip: :meth:`~torchrl_pp.envs.cell.Cell.goal_copy_pose`), the goal image is taken and the bin
is restored (render-only copies, so the bin's real state is untouched).

Layout file format (``.txt``, one object per line, ``#`` starts a comment)::

    # name   x        y       theta
    cube     0.03     -0.02   0.0
    cuboid   -40mm    25mm    90deg

``x``/``y`` take an optional unit ``m`` (default), ``cm`` or ``mm``; ``theta`` ``rad``
(default) or ``deg``.

Examples:
    >>> layout = parse_layout("cube 30mm -20mm 90deg")
    >>> layout[0]
    GoalObject(name='cube', x=0.03, y=-0.02, theta=1.5707963267948966)
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Iterable

__all__ = ["GoalObject", "Goal", "GoalDatabase", "parse_layout", "load_layout", "format_layout"]


@dataclass(frozen=True)
class GoalObject:
    """One object of a goal: its name (in the object set), bin-frame ``x, y`` (m) and ``theta`` (rad)."""

    name: str
    x: float
    y: float
    theta: float


@dataclass
class Goal:
    """A goal of the place bin: its image and the objects it shows (empty for an unknown state).

    ``fine``: its fine height picture (``PickPlaceEnv(fine_images=F)``), ``None`` where there is none.
    """

    image: np.ndarray
    objects: tuple = ()
    source: str = "database"
    fine: np.ndarray | None = None


_NUM = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)([a-z]*)$")


def _value(tok: str, units: dict, where: str) -> float:
    m = _NUM.match(tok.strip().lower())
    if not m or m.group(2) not in units:
        raise ValueError(f"{where}: cannot read {tok!r} (units allowed: {', '.join(u or '(none)' for u in units)})")
    return float(m.group(1)) * units[m.group(2)]


def parse_layout(text: str, *, source: str = "<layout>") -> list:
    """Parse the layout format (see the module docstring) into :class:`GoalObject` s."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.replace(",", " ").split()
        if len(tok) != 4:
            raise ValueError(f"{source}:{n}: expected 'name x y theta', got {line!r}")
        where = f"{source}:{n}"
        x = _value(tok[1], {"": 1.0, "m": 1.0, "cm": 0.01, "mm": 0.001}, where)
        y = _value(tok[2], {"": 1.0, "m": 1.0, "cm": 0.01, "mm": 0.001}, where)
        th = _value(tok[3], {"": 1.0, "rad": 1.0, "deg": math.pi / 180}, where)
        out.append(GoalObject(tok[0], x, y, th))
    if not out:
        raise ValueError(f"{source}: layout has no object")
    return out


def load_layout(path: Path | str) -> list[GoalObject]:
    """Read a layout file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"layout file {str(p)!r} does not exist")
    return parse_layout(p.read_text(), source=str(p))


def format_layout(layout: Iterable[GoalObject]) -> str:
    """Write a layout in the file format (metres, radians)."""
    return "".join(f"{o.name} {o.x:.5f} {o.y:.5f} {o.theta:.5f}\n" for o in layout)


class GoalDatabase:
    """Previously seen place-bin states, sampled as goals during self-supervised collection.

    Args:
        capacity: number of states kept (oldest dropped first).

    Examples:
        >>> db = GoalDatabase(capacity=2)
        >>> db.add(np.zeros((1, 110, 110), np.float32), ())
        >>> len(db), db.sample(np.random.default_rng(0)).source
        (1, 'database')
    """

    def __init__(self, *, capacity: int = 256):
        self.capacity = int(capacity)
        self.entries: list = []

    def __len__(self) -> int:
        return len(self.entries)

    def add(self, image: np.ndarray, objects: Iterable[tuple[int, float, float, float]]) -> None:
        self.entries.append(Goal(np.array(image, copy=True), tuple(objects), "database"))
        if len(self.entries) > self.capacity:
            self.entries.pop(0)

    def sample(self, rng: np.random.Generator) -> Goal:
        if not self.entries:
            raise ValueError("the goal database is empty")
        return self.entries[int(rng.integers(len(self.entries)))]

    def clear(self) -> None:
        self.entries.clear()
