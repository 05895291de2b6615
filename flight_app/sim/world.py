"""The simulated world: a seeded procedural outdoor scene and a numpy ray-casting renderer.

Scene (local NED metres, ground at down = 0): a grid of roads with intersections, parking lots next
to them, a pond, grass; buildings of varied footprint, height and colour, trees, cars and a radio
tower, each with a semantic class, an instance id and a short caption ("red brick building").
Objects are axis-aligned boxes, so a ray hit is one slab test.

Renderer: from a vehicle pose, camera mount and intrinsics, per pixel: RGB (flat colours with face
shading), depth in metres along the optical axis (0 = no return), instance id and class id. Each
object is ray-cast only inside its projected bounding box, so the cost follows the pixels it covers.
An optional D435i-like noise model adds depth error growing with distance squared, holes and a
maximum range.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, camera_to_ned, pixel_rays

#: Semantic classes (id -> name). 0 is "nothing" (sky).
CLASSES: dict[int, str] = {
    0: "sky",
    1: "grass",
    2: "road",
    3: "parking lot",
    4: "water",
    5: "building",
    6: "tree",
    7: "car",
    8: "tower",
}
CLASS_IDS = {v: k for k, v in CLASSES.items()}
_GROUND_COLOURS = {1: (86, 140, 60), 2: (70, 70, 74), 3: (120, 120, 126), 4: (40, 90, 160)}
_SKY = (150, 190, 235)
_GROUND_PALETTE = np.zeros((256, 3), np.uint8)
for _k, _col in _GROUND_COLOURS.items():
    _GROUND_PALETTE[_k] = _col
_GROUND_RES_M = 1.0


@dataclass(frozen=True)
class SceneObject:
    """An axis-aligned box: north / east extent, bottom and top heights above ground, metres."""

    instance_id: int
    class_id: int
    caption: str
    colour: tuple[int, int, int]
    north: tuple[float, float]
    east: tuple[float, float]
    height: tuple[float, float]

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.north[0] + self.north[1]) / 2, (self.east[0] + self.east[1]) / 2)


@dataclass
class World:
    """A scene. ``ground_class`` / ``ground_instance`` rasters cover ``[-half, half)`` in north and east
    at 1 m; ``captions`` maps every instance id (ground regions and objects) to its caption."""

    half_size_m: float
    ground_class: npt.NDArray[np.uint8]
    ground_instance: npt.NDArray[np.int32]
    objects: list[SceneObject]
    captions: dict[int, str] = field(default_factory=dict)
    instance_class: dict[int, int] = field(default_factory=dict)
    seed: int = 0
    road_lines_m: tuple[
        float, ...
    ] = ()  # the centre lines of the north-south roads (east m) and east-west ones (north m)
    _bounds: tuple[tuple[SceneObject, ...], npt.NDArray[np.float64]] | None = field(
        default=None, init=False, repr=False, compare=False
    )

    def object_bounds(self) -> npt.NDArray[np.float64]:
        """(objects, 6): each object's north, east and height extents (low, high), metres; kept
        while ``objects`` holds the same (immutable) objects."""
        objects = tuple(self.objects)
        if self._bounds is None or self._bounds[0] != objects:
            table = np.array([(*o.north, *o.east, *o.height) for o in objects], np.float64).reshape(-1, 6)
            self._bounds = (objects, table)
        return self._bounds[1]

    def _cell(self, metres: npt.NDArray[np.floating]) -> npt.NDArray[np.int64]:
        """The ground raster's row (north) or column (east) index of each coordinate."""
        return np.floor((metres + self.half_size_m) / _GROUND_RES_M).astype(np.int64)

    def ground_at(
        self, north: npt.NDArray[np.floating], east: npt.NDArray[np.floating]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(class, instance) of the ground under each (north, east); grass outside the raster."""
        n = self.ground_class.shape[0]
        i, j = self._cell(north), self._cell(east)
        flat = i * n
        flat += j
        if not flat.size or (i.min() >= 0 and i.max() < n and j.min() >= 0 and j.max() < n):
            return np.take(self.ground_class, flat), np.take(self.ground_instance, flat)
        inside = (i >= 0) & (i < n) & (j >= 0) & (j < n)
        cls = np.full(north.shape, CLASS_IDS["grass"], np.uint8)
        inst = np.zeros(north.shape, np.int32)
        cls[inside] = self.ground_class.reshape(-1)[flat[inside]]
        inst[inside] = self.ground_instance.reshape(-1)[flat[inside]]
        return cls, inst

    def find(self, caption: str) -> list[int]:
        """Instance ids whose caption is exactly ``caption``."""
        return [k for k, v in self.captions.items() if v == caption]


_REFERENT_CLASSES = {CLASS_IDS[c] for c in ("building", "tower", "parking lot", "water")}


def referent_objects(world: World) -> list[SceneObject]:
    """What instructions can name: buildings, the tower, and the ground regions (parking lots, the
    pond) as boxes around their raster cells."""
    out = [o for o in world.objects if o.class_id in _REFERENT_CLASSES]
    half = world.half_size_m
    for inst, cls in world.instance_class.items():
        if cls not in (CLASS_IDS["parking lot"], CLASS_IDS["water"]):
            continue
        rows, cols = np.nonzero(world.ground_instance == inst)
        if rows.size == 0:
            continue
        north = (float(rows.min()) - half, float(rows.max() + 1) - half)
        east = (float(cols.min()) - half, float(cols.max() + 1) - half)
        out.append(SceneObject(inst, cls, world.captions[inst], (0, 0, 0), north, east, (0.0, 0.0)))
    return out


_ROAD_W_M = 8.0
_BUILDING_COLOURS = [
    ("red brick building", (170, 60, 50)),
    ("white building", (235, 235, 230)),
    ("grey office building", (130, 130, 140)),
    ("yellow house", (225, 200, 80)),
    ("blue warehouse", (60, 90, 170)),
]
_CAR_COLOURS = [("white car", (240, 240, 240)), ("red car", (200, 30, 30)), ("black car", (25, 25, 25))]


def generate_world(seed: int = 0, half_size_m: float = 200.0, block_m: float = 80.0) -> World:
    """A procedural town: roads every ``block_m`` metres, buildings, parking lots, trees, cars, a pond
    and a tower. The same seed always gives the same world."""
    town = _Town(seed, half_size_m)
    lines = np.arange(-half_size_m + block_m / 2, half_size_m, block_m)
    town.roads(lines)
    pond = town.pond()
    for bn in lines[:-1]:
        for be in lines[:-1]:
            town.block(bn + _ROAD_W_M / 2 + 4, be + _ROAD_W_M / 2 + 4, block_m - _ROAD_W_M - 8, pond)
    town.tower()
    return World(
        half_size_m,
        town.gclass,
        town.ginst,
        town.objects,
        town.captions,
        town.inst_class,
        seed,
        tuple(float(x) for x in lines),
    )


class _Town:
    """The generator's state while it lays out a town (one random stream, in a fixed order)."""

    def __init__(self, seed: int, half_size_m: float) -> None:
        self.rng = np.random.default_rng(seed)
        self.half = half_size_m
        self.size = int(2 * half_size_m / _GROUND_RES_M)
        self.gclass = np.full((self.size, self.size), CLASS_IDS["grass"], np.uint8)
        self.ginst = np.zeros((self.size, self.size), np.int32)
        self.captions: dict[int, str] = {}
        self.inst_class: dict[int, int] = {}
        self.objects: list[SceneObject] = []

    def new_instance(self, cls: str, caption: str) -> int:
        k = len(self.captions) + 1
        self.captions[k] = caption
        self.inst_class[k] = CLASS_IDS[cls]
        return k

    def cells(self, lo: float, hi: float) -> slice:
        a = int(np.clip(np.floor((lo + self.half) / _GROUND_RES_M), 0, self.size))
        b = int(np.clip(np.ceil((hi + self.half) / _GROUND_RES_M), 0, self.size))
        return slice(a, b)

    def add(
        self,
        cls: str,
        caption: str,
        colour: tuple[int, int, int],
        north: tuple[float, float],
        east: tuple[float, float],
        height_m: float,
    ) -> None:
        k = self.new_instance(cls, caption)
        self.objects.append(SceneObject(k, CLASS_IDS[cls], caption, colour, north, east, (0.0, height_m)))

    def roads(self, lines: npt.NDArray[np.floating]) -> None:
        """North-south roads, then east-west ones, centred on ``lines``."""
        for x in lines:
            k = self.new_instance("road", "asphalt road")
            band = self.cells(x - _ROAD_W_M / 2, x + _ROAD_W_M / 2)
            self.gclass[:, band], self.ginst[:, band] = CLASS_IDS["road"], k
        for x in lines:
            k = self.new_instance("road", "asphalt road")
            band = self.cells(x - _ROAD_W_M / 2, x + _ROAD_W_M / 2)
            self.gclass[band, :], self.ginst[band, :] = CLASS_IDS["road"], k

    def pond(self) -> npt.NDArray[np.bool_]:
        """A pond in one block (never on a road); its mask."""
        pc_n, pc_e = self.rng.uniform(-self.half / 2, self.half / 2, 2)
        pond_r = self.rng.uniform(10.0, 18.0)
        axis = np.arange(self.size) - self.size / 2 + 0.5
        nn, ee = np.meshgrid(axis, axis, indexing="ij")
        pond: npt.NDArray[np.bool_] = ((nn - pc_n) ** 2 + (ee - pc_e) ** 2 < pond_r**2) & (
            self.gclass != CLASS_IDS["road"]
        )
        k = self.new_instance("water", "small pond")
        self.gclass[pond], self.ginst[pond] = CLASS_IDS["water"], k
        return pond

    def block(self, n0: float, e0: float, inner: float, pond: npt.NDArray[np.bool_]) -> None:
        """One block from its south-west corner: a parking lot with cars and a building, or two
        buildings; trees along its east edge. A block whose middle is the pond stays empty."""
        rng = self.rng
        mid_i = int(np.clip(n0 + inner / 2 + self.half, 0, self.size - 1))
        mid_j = int(np.clip(e0 + inner / 2 + self.half, 0, self.size - 1))
        if pond[mid_i, mid_j]:
            return
        if rng.integers(0, 3) == 0:
            self.parking_lot(n0, e0, inner)
            rows = [(n0 + inner / 2 + 4, n0 + inner)]
        else:
            rows = [(n0, n0 + inner / 2 - 2), (n0 + inner / 2 + 2, n0 + inner)]
        for r0, r1 in rows:
            caption, col = _BUILDING_COLOURS[int(rng.integers(0, len(_BUILDING_COLOURS)))]
            tall = rng.random() < 0.25
            height = float(rng.uniform(25, 45) if tall else rng.uniform(6, 18))
            if tall and caption == "white building":
                caption = "tall white building"
            w = float(rng.uniform(10, inner))
            self.add("building", caption, col, (r0, r1), (e0, e0 + w), height)
        for _ in range(int(rng.integers(1, 4))):
            tn = float(rng.uniform(n0, n0 + inner))
            te = e0 + inner - 2
            self.add("tree", "green tree", (40, 110, 40), (tn - 2, tn + 2), (te - 2, te + 2), float(rng.uniform(5, 10)))

    def parking_lot(self, n0: float, e0: float, inner: float) -> None:
        """The block's southern half as a parking lot, with 2-5 cars in a row."""
        k = self.new_instance("parking lot", "parking lot")
        lot = (self.cells(n0, n0 + inner / 2), self.cells(e0, e0 + inner))
        self.gclass[lot], self.ginst[lot] = CLASS_IDS["parking lot"], k
        for c in range(int(self.rng.integers(2, 6))):
            caption, col = _CAR_COLOURS[int(self.rng.integers(0, len(_CAR_COLOURS)))]
            cn = n0 + 3 + 4 * (c % 2) * 1.5
            ce = e0 + 3 + 3.0 * c
            self.add("car", caption, col, (cn, cn + 4.5), (ce, ce + 1.9), 1.5)

    def tower(self) -> None:
        tn, te = self.rng.uniform(-self.half / 2, self.half / 2, 2)
        self.add("tower", "radio tower", (200, 200, 60), (tn, tn + 3), (te, te + 3), 50.0)


@dataclass(frozen=True)
class RenderedFrame:
    rgb: npt.NDArray[np.uint8] | None  # H x W x 3 (None: drawn without colour)
    depth_m: npt.NDArray[np.float32]  # H x W, metres along the optical axis, 0 = no return
    instance: npt.NDArray[np.int32]  # H x W, 0 = sky
    class_id: npt.NDArray[np.uint8] | None  # H x W (None: drawn without colour)


@dataclass(frozen=True)
class DepthNoise:
    """D435i-like depth error: sigma = ``k_per_m`` * z^2 (0.4 m at 10 m), ``hole_rate`` random holes,
    nothing beyond ``max_range_m``."""

    k_per_m: float = 0.004
    hole_rate: float = 0.02
    max_range_m: float = 20.0


def render(
    world: World,
    pose: Pose,
    mount: CameraMount,
    intr: Intrinsics,
    *,
    max_range_m: float = 150.0,
    noise: DepthNoise | None = None,
    rng: np.random.Generator | None = None,
    colour: bool = True,
) -> RenderedFrame:
    """What the camera at ``pose`` on ``mount`` sees: each pixel's ray hits the flat ground or the
    nearest object box (depth along the optical axis, instance, a shade per box face), then takes
    the ground raster's or the object's class and colour; ``noise`` adds D435i-like depth error.
    Without ``colour`` only depth and instances are drawn (``rgb`` and ``class_id`` are None)."""
    r, origin = camera_to_ned(pose, mount)
    h, w = intr.height, intr.width
    rays = pixel_rays(intr)  # (3, N), z = 1: the ray parameter t is the optical-axis depth
    dirs = (r.astype(np.float32) @ rays).reshape(3, h, w)  # NED directions per pixel
    t_best, inst, face, seen = _cast(world, dirs, origin, r, intr, max_range_m, faces=colour)
    t_flat, inst_flat = t_best.reshape(-1), inst.reshape(-1)
    hit_any = np.isfinite(t_flat)
    depth = np.where(hit_any, t_flat, np.float32(0.0))
    obj_px = np.flatnonzero(inst_flat) if colour else None  # the objects' pixels, before the ground's
    ground_px, ground_cls = _ground(world, dirs, origin, t_flat, inst_flat, hit_any)
    rgb = class_id = None
    if obj_px is not None and face is not None:
        rgb, class_id = _colour(h * w, ground_px, ground_cls, obj_px, inst_flat, face.reshape(-1), seen)
    if noise is not None:
        n_pix = h * w
        gen = rng or np.random.default_rng(0)
        error = gen.standard_normal(n_pix, dtype=np.float32)
        error *= np.float32(noise.k_per_m)
        error *= depth
        error *= depth
        depth += error
        holes = gen.random(n_pix, dtype=np.float32) < noise.hole_rate
        holes |= depth > noise.max_range_m
        holes |= depth < 0
        depth[holes] = 0.0
    return RenderedFrame(
        None if rgb is None else rgb.reshape(h, w, 3),
        depth.reshape(h, w),
        inst_flat.reshape(h, w),
        None if class_id is None else class_id.reshape(h, w),
    )


def _cast(
    world: World,
    dirs: npt.NDArray[np.float32],
    origin: npt.NDArray[np.float64],
    r: npt.NDArray[np.float64],
    intr: Intrinsics,
    max_range_m: float,
    faces: bool = True,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32], npt.NDArray[np.int8] | None, list[SceneObject]]:
    """Per pixel: the nearest hit's ray parameter (inf: sky), its object instance (0: ground or
    sky) and, with ``faces``, the axis of the box face hit (0 north, 1 east, 2 down; slab test, each
    box only over its own pixel box); and the objects that won a pixel at some point (a superset of
    those in the image)."""
    _, h, w = dirs.shape
    with np.errstate(divide="ignore"):
        inv = 1.0 / dirs
    inst = np.zeros((h, w), np.int32)
    face_hit = np.zeros((h, w), np.int8) if faces else None
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.float32(-origin[2]) * inv[2]
    # The ground where a ray goes down and meets it within range, else inf (the other rays'
    # t_ground is negative, infinite or NaN and is masked out).
    on_ground = dirs[2] > 1e-6
    on_ground &= t_ground > 0
    on_ground &= t_ground < max_range_m
    t_best = np.where(on_ground, t_ground, np.float32(np.inf))
    o32 = origin.astype(np.float32)
    seen = []
    bounds = world.object_bounds()
    near = _candidates(bounds, origin, max_range_m)
    # Each box's slab planes in NED (north, east, down), low and high.
    lows = np.stack((bounds[:, 0], bounds[:, 2], -bounds[:, 5]), axis=1).astype(np.float32)
    highs = np.stack((bounds[:, 1], bounds[:, 3], -bounds[:, 4]), axis=1).astype(np.float32)
    for k, (v0, v1, u0, u1) in _pixel_boxes(bounds[near], r, origin, intr):
        j = near[k]
        obj = world.objects[j]
        d_lo, d_hi = lows[j] - o32, highs[j] - o32  # the slabs' planes relative to the camera
        iv = inv[:, v0:v1, u0:u1]
        # Where the camera is outside a slab, its nearer plane is where a ray that can hit the box
        # enters it (a ray going the other way misses either way); inside it, the nearer of the two
        # along each ray. t_in / t_out per axis: where each ray enters / leaves each slab.
        outside_low = d_lo > 0
        with np.errstate(invalid="ignore"):
            t_in = np.where(outside_low, d_lo, d_hi)[:, None, None] * iv
            t_out = np.where(outside_low, d_hi, d_lo)[:, None, None] * iv
            for a in np.flatnonzero(~outside_low & (d_hi >= 0)).tolist():
                entry = np.fmin(t_out[a], t_in[a])  # never NaN: one of the two planes is off the ray's origin
                np.fmax(t_out[a], t_in[a], out=t_out[a])
                t_in[a] = entry
        t_near = np.fmax(t_in[0], t_in[1])
        if face_hit is not None:
            face = (t_in[1] > t_in[0]).view(np.int8)  # the slab entered last is the face hit
            np.copyto(face, np.int8(2), where=t_in[2] > t_near)
        np.fmax(t_near, t_in[2], out=t_near)
        t_far = np.fmin(np.fmin(t_out[0], t_out[1]), t_out[2])
        best = t_best[v0:v1, u0:u1]
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < best)
        if not hit.any():
            continue
        np.copyto(best, t_near, where=hit)
        np.copyto(inst[v0:v1, u0:u1], obj.instance_id, where=hit)
        if face_hit is not None:
            np.copyto(face_hit[v0:v1, u0:u1], face, where=hit)
        seen.append(obj)
    return t_best, inst, face_hit, seen


_FACE_SHADE = np.array([0.85, 0.7, 1.0], np.float32)  # by the axis of the face hit: north, east, down


#: The palette rows every frame shares: the sky (row 0), then each ground class c at row 1 + c.
_BASE_RGB = np.concatenate((np.array([_SKY], np.uint8), _GROUND_PALETTE))
_BASE_CLASS = np.concatenate(([0], np.arange(256))).astype(np.uint8)


def _ground(
    world: World,
    dirs: npt.NDArray[np.float32],
    origin: npt.NDArray[np.float64],
    t_flat: npt.NDArray[np.float32],
    inst_flat: npt.NDArray[np.int32],
    hit_any: npt.NDArray[np.bool_],
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.uint8]]:
    """The pixels whose ray ends on the ground and the ground raster's class there; the raster's
    instance (a road, a parking lot, a pond) is written into ``inst_flat``."""
    g = np.flatnonzero(hit_any & (inst_flat == 0))
    d_flat = dirs.reshape(3, -1)
    t_g = np.take(t_flat, g)  # np.take: the fast gather (indexing takes numpy's general path)
    gcls, ginst = world.ground_at(origin[0] + np.take(d_flat[0], g) * t_g, origin[1] + np.take(d_flat[1], g) * t_g)
    inst_flat[g] = ginst
    return g, gcls


def _colour(
    n_pix: int,
    ground_px: npt.NDArray[np.intp],
    ground_cls: npt.NDArray[np.uint8],
    obj_px: npt.NDArray[np.intp],
    inst_flat: npt.NDArray[np.int32],
    face_flat: npt.NDArray[np.int8],
    seen: list[SceneObject],
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """RGB and class per pixel: the sky, the ground class at ``ground_px``, or at ``obj_px`` the
    colour of the object ``_cast`` put there (one of ``seen``) times the shade of the face hit. Each
    pixel gets a row of one palette (sky, ground classes, then three shaded rows per object), read
    by one gather."""
    row = np.zeros(n_pix, np.intp)
    row[ground_px] = ground_cls.astype(np.intp) + 1
    palette, classes = _BASE_RGB, _BASE_CLASS
    if obj_px.size:
        local = np.zeros(max(o.instance_id for o in seen) + 1, np.intp)
        local[[o.instance_id for o in seen]] = np.arange(len(seen))
        row[obj_px] = len(_BASE_RGB) + 3 * local[inst_flat[obj_px]] + face_flat[obj_px]
        shaded = np.array([o.colour for o in seen], np.float32)[:, None, :] * _FACE_SHADE[None, :, None]
        palette = np.concatenate((palette, shaded.astype(np.uint8).reshape(-1, 3)))
        classes = np.concatenate((classes, np.repeat(np.array([o.class_id for o in seen], np.uint8), 3)))
    return np.take(palette, row, axis=0), np.take(classes, row)


_NEAR_M = 0.05  # the camera plane boxes are clipped at
#: The 12 edges of a box whose corners are numbered n * 4 + e * 2 + z (each index 0 or 1): the first
#: and the second corner of each.
_EDGE = np.array([(i, i | b) for b in (1, 2, 4) for i in range(8) if not i & b])
_EDGE_I, _EDGE_J = _EDGE[:, 0], _EDGE[:, 1]
#: Per corner n * 4 + e * 2 + z, which north / east / height bound it takes (0 low, 1 high).
_CORNER_N, _CORNER_E, _CORNER_Z = (np.array([(k >> s) & 1 for k in range(8)]) for s in (2, 1, 0))


def _candidates(bounds: npt.NDArray[np.float64], origin: npt.NDArray[np.float64], max_range_m: float) -> list[int]:
    """Indices of the boxes (rows of :meth:`World.object_bounds`) whose footprint comes within
    ``max_range_m`` of ``origin`` (north, east)."""
    dn = np.maximum(np.maximum(bounds[:, 0] - origin[0], 0.0), origin[0] - bounds[:, 1])
    de = np.maximum(np.maximum(bounds[:, 2] - origin[1], 0.0), origin[1] - bounds[:, 3])
    near: list[int] = np.flatnonzero(np.hypot(dn, de) < max_range_m).tolist()
    return near


def _pixel_boxes(
    bounds: npt.NDArray[np.float64], r: npt.NDArray[np.float64], origin: npt.NDArray[np.float64], intr: Intrinsics
) -> list[tuple[int, tuple[int, int, int, int]]]:
    """For each box in view (a row of ``bounds``, :meth:`World.object_bounds`), its row and the
    (v0, v1, u0, u1) image rectangle holding its projection. A box that straddles the camera plane
    is clipped there first (its clipped vertices are the corners in front and where its edges cross
    the plane), so an object beside or behind the camera does not cost a test of every pixel."""
    if not bounds.size:
        return []
    corners = np.stack(
        (bounds[:, _CORNER_N], bounds[:, 2 + _CORNER_E], -bounds[:, 4 + _CORNER_Z]), axis=-1
    )  # (objects, 8, 3) NED
    cam = (corners - origin) @ r  # corners in camera optical
    front = cam[..., 2] > _NEAR_M
    straddles = np.asarray(front.any(axis=1) & ~front.all(axis=1))
    # The vertices to project: the 8 corners, then the 12 edges' crossings of the camera plane; a
    # box wholly in front keeps its corners, one that straddles the plane its clipped vertices.
    zi, zj = cam[:, _EDGE_I, 2], cam[:, _EDGE_J, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (_NEAR_M - zi) / (zj - zi)
        crossings = cam[:, _EDGE_I] + t[..., None] * (cam[:, _EDGE_J] - cam[:, _EDGE_I])
    vertices = np.concatenate((cam, crossings), axis=1)
    use = np.concatenate((front, straddles[:, None] & (front[:, _EDGE_I] != front[:, _EDGE_J])), axis=1)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        u = intr.fx * vertices[..., 0] / vertices[..., 2] + intr.cx
        v = intr.fy * vertices[..., 1] / vertices[..., 2] + intr.cy
    lo_u, hi_u = np.where(use, u, np.inf).min(axis=1), np.where(use, u, -np.inf).max(axis=1)
    lo_v, hi_v = np.where(use, v, np.inf).min(axis=1), np.where(use, v, -np.inf).max(axis=1)
    u0 = np.maximum(0.0, np.floor(np.maximum(lo_u, -1.0)))
    u1 = np.minimum(intr.width, np.ceil(np.minimum(hi_u, intr.width)) + 1)
    v0 = np.maximum(0.0, np.floor(np.maximum(lo_v, -1.0)))
    v1 = np.minimum(intr.height, np.ceil(np.minimum(hi_v, intr.height)) + 1)
    visible = np.flatnonzero(front.any(axis=1) & (u0 < u1) & (v0 < v1))
    rects = np.stack((v0, v1, u0, u1), axis=1)[visible].astype(np.int64).tolist()
    return list(zip(visible.tolist(), map(tuple, rects), strict=True))
