"""GridWorld maps: text layouts with named, shaped rooms and passages.

A layout is a block of text, one character per cell, row 0 at the top (the smallest ``y``):

====  ==========================================================
char  cell
====  ==========================================================
``#``  wall
``=``  passage: free, between rooms, belongs to no room
``.``  free, belongs to no room
a-z    free, belongs to the room named by that letter
====  ==========================================================

Cell ``(row, col)`` covers ``x in [col, col + 1)`` and ``y in [row, row + 1)`` (``docs/architecture.md``).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

RoomShape = Literal["rectangular", "elliptical", "polygonal", "other"]

FOUR_ROOMS = """
#####################
#aaaaaaaaaa#bbbbbbbb#
#aaaaaaaaaa#bbbbbbbb#
#aaaaaaaaaa#bbbbbbbb#
#aaaaaaaaaa=bbbbbbbb#
#aaaaaaaaaa#bbbbbbbb#
#aaaaaaaaaa#bbbbbbbb#
#aaaaaaaaaa#####=####
#aaaaaaaaaa####dd####
#####=########dddd###
####cccc#####dddddd##
##cccccccc##dddddddd#
#cccccccccc#dddddddd#
#cccccccccc=dddddddd#
#cccccccccc#dddddddd#
#cccccccccc##dddddd##
##cccccccc####dddd###
####cccc#######dd####
#####################
"""
"""The default map: four rooms of different sizes and shapes joined by four passages.

``a`` a large rectangle (top left), ``b`` a smaller rectangle (top right), ``c`` an ellipse (bottom left),
``d`` a diamond-like polygon (bottom right)."""

FOUR_ROOMS_SHAPES = {"a": "rectangular", "b": "rectangular", "c": "elliptical", "d": "polygonal"}

ONE_ROOM = """
#######
#aaaaa#
#aaaaa#
#aaaaa#
#aaaaa#
#aaaaa#
#######
"""
"""A single 5x5 room: the smallest useful map, for quick learning tests."""

LAYOUTS: dict[str, tuple[str, dict[str, str]]] = {
    "four_rooms": (FOUR_ROOMS, FOUR_ROOMS_SHAPES),
    "one_room": (ONE_ROOM, {"a": "rectangular"}),
}


@dataclasses.dataclass(frozen=True, eq=False)
class Layout:
    """A parsed map. All arrays are numpy (static data, baked into jitted code as constants)."""

    walls: np.ndarray  # bool[H, W]
    room_ids: np.ndarray  # int32[H, W]: index into room_names, -1 for walls, passages and roomless cells
    room_names: tuple[str, ...]  # one letter per room, sorted
    room_shapes: tuple[str, ...]  # the shape of each room
    passages: np.ndarray  # bool[H, W]

    @property
    def shape(self) -> tuple[int, int]:
        return self.walls.shape

    @property
    def free_cells(self) -> np.ndarray:
        """``int32[F, 2]`` (row, col) of every free cell, row-major."""
        return np.argwhere(~self.walls).astype(np.int32)

    def room_centre(self, room: int) -> tuple[int, int]:
        """The room's cell nearest its centroid (row, col)."""
        cells = np.argwhere(self.room_ids == room)
        centroid = cells.mean(axis=0)
        return tuple(int(v) for v in cells[np.argmin(((cells - centroid) ** 2).sum(axis=1))])

    def to_text(self) -> str:
        """The layout back as text (inverse of :func:`parse_layout`)."""
        chars = np.full(self.walls.shape, ".")
        chars[self.walls] = "#"
        chars[self.passages] = "="
        for i, name in enumerate(self.room_names):
            chars[self.room_ids == i] = name
        return "\n".join("".join(row) for row in chars)


def parse_layout(text: str, room_shapes: dict[str, str] | None = None) -> Layout:
    """Parse a text layout (see the module docstring) into a :class:`Layout`.

    ``room_shapes`` maps room letters to a shape (``rectangular``, ``elliptical``, ``polygonal`` or
    ``other``); rooms not named there are ``other``. Raises ``ValueError`` on ragged rows, unknown
    characters, a map without free cells or one that is not closed by walls.
    """
    rows = [line for line in text.strip("\n").splitlines() if line.strip()]
    if not rows:
        raise ValueError("empty layout")
    width = len(rows[0])
    if any(len(r) != width for r in rows):
        raise ValueError(f"ragged layout: row lengths {sorted({len(r) for r in rows})}")
    chars = np.array([list(r) for r in rows])
    allowed = set("#=.abcdefghijklmnopqrstuvwxyz")
    bad = set(chars.ravel()) - allowed
    if bad:
        raise ValueError(f"unknown layout characters {sorted(bad)}; valid: '#', '=', '.', 'a'-'z'")
    walls = chars == "#"
    if walls.all():
        raise ValueError("layout has no free cell")
    border = np.concatenate([walls[0], walls[-1], walls[:, 0], walls[:, -1]])
    if not border.all():
        raise ValueError("layout must be closed: every border cell must be a wall '#'")
    names = tuple(sorted(set(chars.ravel()) - set("#=.")))
    room_shapes = dict(room_shapes or {})
    unknown = set(room_shapes) - set(names)
    if unknown:
        raise ValueError(f"room_shapes names rooms {sorted(unknown)} not in the layout (rooms: {names})")
    valid_shapes = ("rectangular", "elliptical", "polygonal", "other")
    for letter, shape in room_shapes.items():
        if shape not in valid_shapes:
            raise ValueError(f"room {letter!r}: unknown shape {shape!r}; valid choices: {valid_shapes}")
    room_ids = np.full(walls.shape, -1, np.int32)
    for i, name in enumerate(names):
        room_ids[chars == name] = i
    unreachable = unreachable_cells(walls)
    if unreachable.any():
        rooms = sorted({str(c) for c in chars[unreachable]} - set("=."))
        raise ValueError(f"layout is not connected: {int(unreachable.sum())} free cells (rooms {rooms or 'none'}) "
                         "cannot be reached from the first free cell; give every room a passage '='")
    return Layout(
        walls=walls,
        room_ids=room_ids,
        room_names=names,
        room_shapes=tuple(room_shapes.get(n, "other") for n in names),
        passages=chars == "=",
    )


def unreachable_cells(walls: np.ndarray) -> np.ndarray:
    """``bool[H, W]``: the free cells that 4-connected moves cannot reach from the first free cell (row-major)."""
    seen = np.zeros_like(walls)
    start = tuple(np.argwhere(~walls)[0])
    seen[start] = True
    stack = [start]
    while stack:
        r, c = stack.pop()
        for rr, cc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if not walls[rr, cc] and not seen[rr, cc]:
                seen[rr, cc] = True
                stack.append((rr, cc))
    return ~walls & ~seen


def make_layout(name_or_text: str, room_shapes: dict[str, str] | None = None) -> Layout:
    """A named layout (``four_rooms``, ``one_room``) or a text layout (anything containing a newline)."""
    if "\n" in name_or_text:
        return parse_layout(name_or_text, room_shapes)
    if name_or_text not in LAYOUTS:
        raise ValueError(
            f"unknown layout {name_or_text!r}; valid choices: {', '.join(map(repr, LAYOUTS))} "
            "or a text layout"
        )
    text, shapes = LAYOUTS[name_or_text]
    return parse_layout(text, room_shapes or shapes)
