"""Procedural indoor floor plans on a grid of ``CELL_M`` square cells.

A plan is binary-space-partitioned into rooms, some splits leaving a corridor between the two
halves; doors (``DOOR_CELLS`` wide) join the regions along a random spanning tree plus a few
loops; landmarks (named, coloured full-height furniture blocks) stand inside rooms. Walls take
the material of the room they face, so each room looks different from inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navida_data.lazy import lazy

cv2 = lazy("cv2")  # OpenCV loads on first use: importing this module (for options, --help) does not

CELL_M = 0.25
DOOR_CELLS = 5
MIN_ROOM_CELLS = 12
CORRIDOR_CELLS = 6

COLOURS: dict[str, tuple[int, int, int]] = {
    "red": (178, 48, 44), "blue": (52, 88, 170), "green": (56, 140, 70), "yellow": (214, 182, 52),
    "orange": (222, 120, 40), "purple": (118, 62, 150), "pink": (220, 130, 160), "teal": (40, 140, 140),
    "white": (226, 226, 218), "brown": (120, 80, 50), "grey": (128, 128, 128), "black": (40, 40, 44),
    "beige": (196, 178, 140), "cream": (232, 222, 190),
}
CORRIDOR_COLOURS = ["grey", "beige", "cream"]
ROOM_COLOURS = ["red", "blue", "green", "yellow", "orange", "purple", "pink", "teal", "white", "brown"]
WALL_TEXTURES = ("plain", "stripes", "bricks", "panels", "tiles")
LANDMARK_OBJECTS = ("bookshelf", "cabinet", "pillar", "fridge", "locker", "wardrobe")
LANDMARK_COLOURS = ["red", "blue", "green", "yellow", "orange", "purple", "white", "black", "brown", "teal"]
FLOOR_COLOURS = [(150, 110, 70), (110, 100, 92), (170, 150, 120), (90, 96, 110), (140, 130, 110)]

WALL = 1
"""Material offset: grid value 0 is free, 1 a wall (coloured by the room it faces), >= 2 a landmark."""


@dataclass(frozen=True)
class Room:
    name: str          # "the blue room", "the hallway"
    colour: str
    texture: str
    floor: tuple[int, int, int]
    is_corridor: bool


@dataclass(frozen=True)
class Landmark:
    name: str          # "the red bookshelf"
    colour: str
    obj: str
    room: int
    cells: tuple[tuple[int, int], ...]   # (row, col)

    @property
    def centre_m(self) -> tuple[float, float]:
        """(x, z) of the block's centre in metres."""
        rows = [r for r, _ in self.cells]
        cols = [c for _, c in self.cells]
        return ((min(cols) + max(cols) + 1) / 2 * CELL_M, (min(rows) + max(rows) + 1) / 2 * CELL_M)


@dataclass(frozen=True)
class FloorPlan:
    grid: np.ndarray        # (rows, cols) int16: 0 free, 1 wall, 2 + i landmark i
    rooms_of: np.ndarray    # (rows, cols) int16 room index of free cells, -1 elsewhere
    rooms: tuple[Room, ...]
    landmarks: tuple[Landmark, ...]
    doors: tuple[tuple[int, int], ...]  # door cells (row, col)

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape  # type: ignore[return-value]

    def room_at(self, x: float, z: float) -> int:
        r, c = int(z // CELL_M), int(x // CELL_M)
        if 0 <= r < self.grid.shape[0] and 0 <= c < self.grid.shape[1]:
            return int(self.rooms_of[r, c])
        return -1


def _split(rng: np.random.Generator, grid: np.ndarray, r0: int, c0: int, r1: int, c1: int,
           corridors: list[tuple[int, int, int, int]], depth: int) -> None:
    """Split the free rectangle [r0, r1) x [c0, c1) with walls, recursively."""
    h, w = r1 - r0, c1 - c0
    vertical = w > h if w != h else bool(rng.random() < 0.5)
    span = w if vertical else h
    if span < 2 * MIN_ROOM_CELLS + 1 or (depth >= 2 and rng.random() < 0.25):
        return
    corridor = depth <= 1 and span >= 2 * MIN_ROOM_CELLS + CORRIDOR_CELLS + 2 and rng.random() < 0.5
    gap = CORRIDOR_CELLS + 1 if corridor else 0
    lo, hi = MIN_ROOM_CELLS, span - MIN_ROOM_CELLS - 1 - gap
    s = int(rng.integers(lo, hi + 1))
    if vertical:
        grid[r0:r1, c0 + s] = WALL
        if corridor:
            grid[r0:r1, c0 + s + gap] = WALL
            corridors.append((r0, c0 + s + 1, r1, c0 + s + gap))
        _split(rng, grid, r0, c0, r1, c0 + s, corridors, depth + 1)
        _split(rng, grid, r0, c0 + s + gap + 1, r1, c1, corridors, depth + 1)
    else:
        grid[r0 + s, c0:c1] = WALL
        if corridor:
            grid[r0 + s + gap, c0:c1] = WALL
            corridors.append((r0 + s + 1, c0, r0 + s + gap, c1))
        _split(rng, grid, r0, c0, r0 + s, c1, corridors, depth + 1)
        _split(rng, grid, r0 + s + gap + 1, c0, r1, c1, corridors, depth + 1)


def _label(free: np.ndarray) -> tuple[int, np.ndarray]:
    n, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    return n - 1, labels.astype(np.int32) - 1  # background (walls) becomes -1


def _door_candidates(grid: np.ndarray, labels: np.ndarray) -> dict[tuple[int, int], list[tuple[int, int, int]]]:
    """(region a, region b) -> [(row, col, axis)] of door runs that would join a and b."""
    rows, cols = grid.shape
    out: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
    wall = grid == WALL
    # axis 0: a vertical wall separating left/right; the door runs down the rows.
    left = np.full_like(labels, -1)
    right = np.full_like(labels, -1)
    left[:, 1:] = labels[:, :-1]
    right[:, :-1] = labels[:, 1:]
    up = np.full_like(labels, -1)
    down = np.full_like(labels, -1)
    up[1:, :] = labels[:-1, :]
    down[:-1, :] = labels[1:, :]
    for axis, (a, b) in enumerate(((left, right), (up, down))):
        ok = wall & (a >= 0) & (b >= 0) & (a != b)
        for r, c in zip(*np.nonzero(ok)):
            run = [(r + k, c) if axis == 0 else (r, c + k) for k in range(DOOR_CELLS)]
            if all(0 <= rr < rows and 0 <= cc < cols and ok[rr, cc] and a[rr, cc] == a[r, c]
                   and b[rr, cc] == b[r, c] for rr, cc in run):
                key = (int(min(a[r, c], b[r, c])), int(max(a[r, c], b[r, c])))
                out.setdefault(key, []).append((int(r), int(c), axis))
    return out


def generate_floorplan(rng: np.random.Generator, n_landmarks: int | None = None) -> FloorPlan:
    """A random floor plan; deterministic for a given generator state."""
    rows, cols = int(rng.integers(40, 57)), int(rng.integers(40, 57))
    grid = np.zeros((rows, cols), np.int16)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = WALL
    corridors: list[tuple[int, int, int, int]] = []
    _split(rng, grid, 1, 1, rows - 1, cols - 1, corridors, 0)

    n, labels = _label(grid == 0)
    cands = _door_candidates(grid, labels)
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    doors: list[tuple[int, int]] = []
    keys = sorted(cands)
    for idx in rng.permutation(len(keys)):
        a, b = keys[idx]
        joins = find(a) != find(b)
        if not joins and rng.random() > 0.15:
            continue
        parent[find(a)] = find(b)
        options = cands[keys[idx]]
        # prefer a door near the middle of the shared wall
        mid = len(options) // 2
        pick = options[int(np.clip(mid + rng.integers(-len(options) // 3, len(options) // 3 + 1),
                                   0, len(options) - 1))]
        r, c, axis = pick
        for k in range(DOOR_CELLS):
            rr, cc = (r + k, c) if axis == 0 else (r, c + k)
            grid[rr, cc] = 0
            doors.append((rr, cc))

    # rooms: regions of the wall-only plan (door cells join the room with the smaller label)
    rooms_of = np.where(grid == 0, -1, -1).astype(np.int16)
    rooms_of[labels >= 0] = labels[labels >= 0]
    for rr, cc in doors:
        nb = [labels[r2, c2] for r2, c2 in ((rr - 1, cc), (rr + 1, cc), (rr, cc - 1), (rr, cc + 1))
              if 0 <= r2 < rows and 0 <= c2 < cols and labels[r2, c2] >= 0]
        rooms_of[rr, cc] = min(nb) if nb else -1

    colours = list(rng.permutation(ROOM_COLOURS))
    corridor_of = []
    for i in range(n):
        cells = np.argwhere(labels == i)
        r0, c0 = cells.min(0)
        r1, c1 = cells.max(0) + 1
        corridor_of.append(any(r0 == a and c0 == b for a, b, _, _ in corridors)
                           or min(r1 - r0, c1 - c0) <= CORRIDOR_CELLS)
    several_corridors = sum(corridor_of) > 1
    rooms: list[Room] = []
    k_corr = 0
    for i in range(n):
        if corridor_of[i]:
            colour = CORRIDOR_COLOURS[k_corr % len(CORRIDOR_COLOURS)]
            k_corr += 1
            name = f"the {colour} hallway" if several_corridors else "the hallway"
            texture = "tiles"
        else:
            colour = str(colours[i % len(colours)])
            name = f"the {colour} room"
            texture = str(WALL_TEXTURES[int(rng.integers(len(WALL_TEXTURES)))])
        floor = FLOOR_COLOURS[int(rng.integers(len(FLOOR_COLOURS)))]
        rooms.append(Room(name, colour, texture, floor, corridor_of[i]))
    # disambiguate repeated names ("the red room 2")
    seen: dict[str, int] = {}
    for i, room in enumerate(rooms):
        seen[room.name] = seen.get(room.name, 0) + 1
        if seen[room.name] > 1:
            rooms[i] = Room(f"{room.name} {seen[room.name]}", room.colour, room.texture, room.floor,
                            room.is_corridor)

    landmarks = _place_landmarks(rng, grid, rooms_of, rooms, doors,
                                 n_landmarks if n_landmarks is not None else int(rng.integers(4, 8)))
    return FloorPlan(grid, rooms_of, tuple(rooms), tuple(landmarks), tuple(doors))


def _place_landmarks(rng: np.random.Generator, grid: np.ndarray, rooms_of: np.ndarray,
                     rooms: list[Room], doors: list[tuple[int, int]], count: int) -> list[Landmark]:
    free = (grid == 0).astype(np.uint8)
    clearance = cv2.distanceTransform(free, cv2.DIST_L2, 3)
    door_mask = np.zeros_like(free)
    for r, c in doors:
        door_mask[max(r - 6, 0):r + 7, max(c - 6, 0):c + 7] = 1
    used: set[tuple[str, str]] = set()
    out: list[Landmark] = []
    candidate_rooms = [i for i, r in enumerate(rooms) if not r.is_corridor] or list(range(len(rooms)))
    for _ in range(count * 10):
        if len(out) >= count:
            break
        room = candidate_rooms[int(rng.integers(len(candidate_rooms)))]
        ok = np.argwhere((rooms_of == room) & (clearance >= 4) & (door_mask == 0))
        if len(ok) == 0:
            continue
        r, c = ok[int(rng.integers(len(ok)))]
        # keep it near a wall (furniture), 2 cells of floor behind it is fine too
        cells = ((r, c), (r + 1, c), (r, c + 1), (r + 1, c + 1))
        if any(grid[rr, cc] != 0 for rr, cc in cells):
            continue
        colour = str(LANDMARK_COLOURS[int(rng.integers(len(LANDMARK_COLOURS)))])
        obj = str(LANDMARK_OBJECTS[int(rng.integers(len(LANDMARK_OBJECTS)))])
        if (colour, obj) in used:
            continue
        trial = grid.copy()
        for rr, cc in cells:
            trial[rr, cc] = 2 + len(out)
        n_before = cv2.connectedComponents((grid == 0).astype(np.uint8), connectivity=4)[0]
        n_after = cv2.connectedComponents((trial == 0).astype(np.uint8), connectivity=4)[0]
        if n_after != n_before:
            continue
        grid[:] = trial
        rooms_of[trial != 0] = -1
        used.add((colour, obj))
        out.append(Landmark(f"the {colour} {obj}", colour, obj, room,
                            tuple((int(a), int(b)) for a, b in cells)))
    return out


Rect = tuple[float, float, float, float]
"""(x0, z0, x1, z1) on the floor, metres."""


def cell_rects(mask: np.ndarray) -> list[Rect]:
    """The cells of ``mask`` (rows x cols, True where set) as few rectangles ``(x0, z0, x1, z1)`` in
    metres: each row's runs of set cells, a run continued down the rows while the same run repeats."""
    open_: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    out: list[Rect] = []

    def close(c0: int, c1: int, r0: int, r1: int) -> None:
        out.append((c0 * CELL_M, r0 * CELL_M, c1 * CELL_M, r1 * CELL_M))

    for r in range(mask.shape[0] + 1):
        runs: set[tuple[int, int]] = set()
        if r < mask.shape[0]:
            row = np.concatenate(([0], mask[r].astype(np.int8), [0]))
            edges = np.flatnonzero(np.diff(row))
            runs = {(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])}
        for run in sorted(set(open_) - runs):
            close(*run, open_.pop(run), r)
        for run in runs - set(open_):
            open_[run] = r
    return sorted(out)


def wall_rects(plan: FloorPlan) -> tuple[list[Rect], list[Rect]]:
    """The plan's walls and its landmark blocks, each as :func:`cell_rects` rectangles (metres)."""
    return cell_rects(plan.grid == WALL), cell_rects(plan.grid >= WALL + 1)
