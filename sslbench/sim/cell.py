"""The simulated bin-picking cell: a box-built bin, two object sets, dropping and settling.

The bin's inner floor is the world plane z = 0 and its inner area is ``BIN_INNER`` metres square,
centred on the origin; the heightmap bounds (:func:`bin_bounds`) cover that area less 5 mm per side.
Objects come from primitive shapes (fast to simulate and to render) and from meshes that ship with
``pybullet_data`` (duck, mug, teddy, jenga block, lego brick, procedural random_urdfs blobs).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as p
import pybullet_data

from sslbench.errors import UserError

BIN_INNER = 0.42  # m, inner side of the square bin
WORKSPACE = 0.41  # m, side of the heightmap bounds: the inner area less 5 mm, so the walls stay outside
WALL_HEIGHT = 0.12  # m
WALL_THICKNESS = 0.02  # m
BOUNDS_TOP = 0.30  # m above the floor: top of the heightmap bounds
TIME_STEP = 1.0 / 240.0  # s
SOLVER_ITERATIONS = 10
BIN_COLOR = (0.35, 0.37, 0.40, 1.0)


@dataclass(frozen=True)
class ObjectSpec:
    """One object type: a primitive (``box`` half-extents, ``cylinder`` (radius, length), ``sphere`` (radius,))
    or a ``urdf`` from pybullet_data scaled by ``scale``; mass in kg, Coulomb friction, RGBA colour."""

    name: str
    kind: str
    size: tuple[float, ...] = ()
    urdf: str = ""
    scale: float = 1.0
    mass: float = 0.1
    friction: float = 0.8
    color: tuple[float, float, float, float] | None = None


#: 12 distinct everyday-like objects for 10-12-object clutter scenes (the paper's online set).
ONLINE_OBJECTS: tuple[ObjectSpec, ...] = (
    ObjectSpec("cereal_box", "box", (0.075, 0.055, 0.025), mass=0.30, friction=0.7, color=(0.85, 0.20, 0.15, 1)),
    ObjectSpec("soup_can", "cylinder", (0.033, 0.10), mass=0.35, friction=0.6, color=(0.80, 0.75, 0.70, 1)),
    ObjectSpec("bottle", "cylinder", (0.032, 0.17), mass=0.25, friction=0.5, color=(0.20, 0.55, 0.85, 1)),
    ObjectSpec("book", "box", (0.070, 0.050, 0.012), mass=0.30, friction=0.8, color=(0.20, 0.45, 0.25, 1)),
    ObjectSpec("sponge", "box", (0.045, 0.030, 0.017), mass=0.03, friction=1.0, color=(0.95, 0.85, 0.20, 1)),
    ObjectSpec("tennis_ball", "sphere", (0.032,), mass=0.06, friction=0.9, color=(0.80, 0.95, 0.25, 1)),
    ObjectSpec("tuna_can", "cylinder", (0.043, 0.033), mass=0.17, friction=0.6, color=(0.70, 0.70, 0.75, 1)),
    ObjectSpec("soap_bar", "box", (0.045, 0.028, 0.015), mass=0.12, friction=0.5, color=(0.95, 0.95, 0.95, 1)),
    ObjectSpec("rubber_duck", "urdf", urdf="duck_vhacd.urdf", mass=0.10, friction=0.9),
    ObjectSpec("mug", "urdf", urdf="objects/mug.urdf", scale=0.9, mass=0.25, friction=0.7),
    ObjectSpec("teddy", "urdf", urdf="teddy_vhacd.urdf", mass=0.10, friction=1.0, color=(0.60, 0.40, 0.25, 1)),
    ObjectSpec("wood_block", "urdf", urdf="jenga/jenga.urdf", mass=0.05, friction=0.7),
)

#: Simple objects for 4-object pretraining scenes (the paper's offline set); none is in the online set.
OFFLINE_OBJECTS: tuple[ObjectSpec, ...] = (
    ObjectSpec("cube", "box", (0.025, 0.025, 0.025), mass=0.10, friction=0.8, color=(0.90, 0.45, 0.10, 1)),
    ObjectSpec("cuboid", "box", (0.045, 0.022, 0.022), mass=0.12, friction=0.8, color=(0.30, 0.30, 0.85, 1)),
    ObjectSpec("slab", "box", (0.050, 0.040, 0.010), mass=0.10, friction=0.8, color=(0.85, 0.25, 0.60, 1)),
    ObjectSpec("puck", "cylinder", (0.035, 0.030), mass=0.10, friction=0.8, color=(0.15, 0.70, 0.65, 1)),
    ObjectSpec("lego_brick", "urdf", urdf="lego/lego.urdf", scale=1.8, mass=0.05, friction=0.8),
    ObjectSpec("blob_a", "urdf", urdf="random_urdfs/000/000.urdf", scale=0.8, mass=0.10, friction=0.8),
    ObjectSpec("blob_b", "urdf", urdf="random_urdfs/004/004.urdf", scale=0.8, mass=0.10, friction=0.8,
               color=(0.85, 0.80, 0.20, 1)),
    # a large heavy box: only grasps near its centre of mass hold (the peel torque), as on the online set's
    # cereal box and book; replaced a third random blob that almost never sealed (3% of 273 attempts)
    ObjectSpec("heavy_box", "box", (0.070, 0.050, 0.020), mass=0.40, friction=0.8, color=(0.55, 0.25, 0.80, 1)),
)

OBJECT_SETS = {"online": ONLINE_OBJECTS, "offline": OFFLINE_OBJECTS}


def bin_bounds() -> np.ndarray:
    """Heightmap bounds ``[[x0,x1],[y0,y1],[z0,z1]]`` (metres): the bin's inner area, 5 mm in from the walls."""
    h = WORKSPACE / 2
    return np.array([[-h, h], [-h, h], [0.0, BOUNDS_TOP]])


def pixel_size(resolution: int) -> float:
    """Heightmap pixel size (m) at ``resolution`` cells per side (as ingest computes it from the bounds)."""
    b = bin_bounds()
    return float(max(b[0, 1] - b[0, 0], b[1, 1] - b[1, 0]) / int(resolution))


def parse_object_count(text: str) -> tuple[int, int]:
    """``"10-12"`` -> (10, 12); ``"4"`` -> (4, 4)."""
    try:
        parts = [int(x) for x in str(text).split("-")]
    except ValueError:
        raise UserError(f"--objects must be N or LO-HI (e.g. 10-12), got {text!r}") from None
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2 or not 1 <= parts[0] <= parts[1] <= 20:
        raise UserError(f"--objects must be N or LO-HI with 1 <= LO <= HI <= 20, got {text!r}")
    return parts[0], parts[1]


@dataclass
class Cell:
    """One PyBullet client holding the bin and the objects currently in it."""

    client: int
    bin_id: int
    objects: dict[int, ObjectSpec] = field(default_factory=dict)

    def close(self) -> None:
        p.disconnect(physicsClientId=self.client)


def make_cell() -> Cell:
    """A fresh DIRECT client with gravity, a fixed time step and the bin (one fixed multi-box body)."""
    client = p.connect(p.DIRECT)
    p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.setPhysicsEngineParameter(fixedTimeStep=TIME_STEP, numSolverIterations=SOLVER_ITERATIONS,
                                deterministicOverlappingPairs=1, physicsClientId=client)
    return Cell(client=client, bin_id=_make_bin(client))


def _make_bin(client: int) -> int:
    h, t, wh = BIN_INNER / 2, WALL_THICKNESS, WALL_HEIGHT
    half = [[h + t, h + t, t / 2], [t / 2, h + t, wh / 2], [t / 2, h + t, wh / 2],
            [h + t, t / 2, wh / 2], [h + t, t / 2, wh / 2]]
    pos = [[0, 0, -t / 2], [h + t / 2, 0, wh / 2], [-h - t / 2, 0, wh / 2],
           [0, h + t / 2, wh / 2], [0, -h - t / 2, wh / 2]]
    col = p.createCollisionShapeArray([p.GEOM_BOX] * 5, halfExtents=half, collisionFramePositions=pos,
                                      physicsClientId=client)
    vis = p.createVisualShapeArray([p.GEOM_BOX] * 5, halfExtents=half, visualFramePositions=pos,
                                   rgbaColors=[BIN_COLOR] * 5, physicsClientId=client)
    body = p.createMultiBody(0, col, vis, [0, 0, 0], physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=client)
    return body


def spawn_object(cell: Cell, spec: ObjectSpec, position, orientation) -> int:
    """Create one object of ``spec`` at a pose; returns its body id."""
    c = cell.client
    if spec.kind == "urdf":
        body = p.loadURDF(spec.urdf, position, orientation, globalScaling=spec.scale, physicsClientId=c)
        if spec.color is not None:
            p.changeVisualShape(body, -1, rgbaColor=spec.color, textureUniqueId=-1, physicsClientId=c)
    else:
        if spec.kind == "box":
            kw_c = kw_v = {"halfExtents": spec.size}
        elif spec.kind == "cylinder":
            kw_c = {"radius": spec.size[0], "height": spec.size[1]}
            kw_v = {"radius": spec.size[0], "length": spec.size[1]}
        elif spec.kind == "sphere":
            kw_c = kw_v = {"radius": spec.size[0]}
        else:
            raise ValueError(f"unknown object kind {spec.kind!r}")
        geom = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE}[spec.kind]
        col = p.createCollisionShape(geom, physicsClientId=c, **kw_c)
        vis = p.createVisualShape(geom, rgbaColor=spec.color or (0.7, 0.7, 0.7, 1), physicsClientId=c, **kw_v)
        body = p.createMultiBody(spec.mass, col, vis, position, orientation, physicsClientId=c)
    p.changeDynamics(body, -1, mass=spec.mass, lateralFriction=spec.friction, rollingFriction=0.001,
                     spinningFriction=0.001, physicsClientId=c)
    cell.objects[body] = spec
    return body


def drop_objects(cell: Cell, specs: list[ObjectSpec], rng: np.random.Generator) -> None:
    """Drop the objects one above the other at random poses over the bin, then settle."""
    margin = 0.07
    lo, hi = -BIN_INNER / 2 + margin, BIN_INNER / 2 - margin
    for i, spec in enumerate(specs):
        xy = rng.uniform(lo, hi, size=2)
        quat = p.getQuaternionFromEuler(rng.uniform(-np.pi, np.pi, size=3).tolist())
        spawn_object(cell, spec, [float(xy[0]), float(xy[1]), 0.10 + 0.06 * i], quat)
    settle(cell, max_steps=int(2.5 / TIME_STEP))


def settle(cell: Cell, max_steps: int = 240, check_every: int = 24, speed: float = 0.02) -> None:
    """Step until every object is slower than ``speed`` m/s (checked every ``check_every`` steps), then
    remove the objects that left the bin."""
    c = cell.client
    for step in range(1, max_steps + 1):
        p.stepSimulation(physicsClientId=c)
        if step % check_every == 0:
            fast = False
            for body in cell.objects:
                lin, ang = p.getBaseVelocity(body, physicsClientId=c)
                if np.linalg.norm(lin) > speed or np.linalg.norm(ang) > 10 * speed:
                    fast = True
                    break
            if not fast:
                break
    remove_escaped(cell)


def remove_escaped(cell: Cell) -> None:
    """Remove objects whose centre is outside the bin's inner area or below the floor."""
    h = BIN_INNER / 2
    for body in list(cell.objects):
        pos, _ = p.getBasePositionAndOrientation(body, physicsClientId=cell.client)
        if abs(pos[0]) > h or abs(pos[1]) > h or pos[2] < -0.05:
            remove_object(cell, body)


def remove_object(cell: Cell, body: int) -> None:
    p.removeBody(body, physicsClientId=cell.client)
    cell.objects.pop(body, None)


def sample_scene(object_set: str, count: tuple[int, int], rng: np.random.Generator) -> list[ObjectSpec]:
    """The object types of one scene: ``count`` drawn from ``object_set``, distinct while the set lasts."""
    specs = OBJECT_SETS[object_set]
    n = int(rng.integers(count[0], count[1] + 1))
    order = []
    while len(order) < n:
        order.extend(rng.permutation(len(specs)).tolist())
    return [specs[i] for i in order[:n]]
