"""The scenario model: frozen dataclasses of a resolved scenario (docs/architecture.md section 3).

The leaf of setfleet: it imports nothing else of setfleet but the root error, so every
layer may use it. :mod:`.validate` builds a :class:`Scenario` from a document (every
check and default), :mod:`.load` reads one from a built-in name, a file or a text.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
import tomli_w
from shapely.geometry import Polygon, box

from setfleet.protocol.errors import SetfleetError


class ScenarioError(SetfleetError, ValueError):
    """A scenario that cannot run: ``key`` names the offending key."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"scenario key '{key}': {reason}")
        self.key = key
        self.reason = reason


@dataclass(frozen=True)
class Obstacle:
    """A convex polytope: its vertices in 3D and their ground-plane hull."""

    vertices: tuple[tuple[float, float, float], ...]
    footprint: Polygon  # convex hull of the vertices projected on z = 0
    height: float  # largest vertex z

    @property
    def vertex_array(self) -> np.ndarray:
        return np.asarray(self.vertices, dtype=float)


@dataclass(frozen=True)
class Uavs:
    count: int
    altitude_m: float
    speed_mps: float
    max_turn_rad: float
    start: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class Sensor:
    fov_full_angle_rad: tuple[float, float]  # across track, along track
    noise_box_m: tuple[float, float]
    # An imperfect detector (issue 12). The defaults are the paper's perfect one.
    detection_probability: float = 1.0  # per view of a target in the visible FoV
    max_misses: int = 0  # q: each target is missed in at most this many views
    false_alarm_rate: float = 0.0  # expected false detections per UAV and step (Poisson)

    @property
    def imperfect(self) -> bool:
        """The detector can miss or make things up: the world then records misses and
        false alarms in its truth."""
        return self.detection_probability < 1.0 or self.max_misses > 0 or self.false_alarm_rate > 0.0


@dataclass(frozen=True)
class Targets:
    count: int
    max_speed_mps: float
    perturbation: str
    positions: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Comms:
    graph: str
    edges: tuple[tuple[int, int], ...]
    range_m: float
    # Sets sent as cuts of a base the fleet shares (issue 13, agents/shared.py): off by
    # default, as it moved bare-square's Zbar emptying from step 227 to 313 (README).
    shared_bases: bool = False


@dataclass(frozen=True)
class PlannerSpec:
    kind: str
    horizon: int
    headings: int
    alpha: float
    mu: float
    criterion: str


@dataclass(frozen=True)
class Partition:
    from_step: int
    to_step: int
    edges: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class Kill:
    uav: int
    at_step: int


@dataclass(frozen=True)
class Freeze:
    """UAV ``uav`` pauses once its state of ``at_step`` is out and is back at step
    ``at_step + steps`` (``back_step``): lockstep waits for it there, so a freeze run
    is one run whatever the machine's load."""

    uav: int
    at_step: int
    steps: int

    @property
    def back_step(self) -> int:
        return self.at_step + self.steps


@dataclass(frozen=True)
class Faults:
    drop_probability: float
    delay_steps: int
    partitions: tuple[Partition, ...]
    kills: tuple[Kill, ...]
    freezes: tuple[Freeze, ...]
    latency_ms: float
    jitter_ms: float

    def scheduled_out(self, uav: int, step: int) -> bool:
        """Whether the scenario itself takes ``uav`` off the bus by step ``step`` + 1 (a kill or
        a freeze): its disappearance is then the fault being tested, and its peers step on
        without it. Any other disappearance is the transport's (a router restarted, a link
        stalled past its lease), which lockstep waits out."""
        return any(f.uav == uav and f.at_step <= step + 1 for f in self.kills + self.freezes)

    def kill_step(self, uav: int) -> int | None:
        """The step at which ``uav`` is killed (its first kill), None if never."""
        return min((k.at_step for k in self.kills if k.uav == uav), default=None)

    def back_steps(self, uav: int) -> frozenset[int]:
        """The steps at which ``uav`` comes back from its freezes."""
        return frozenset(f.back_step for f in self.freezes if f.uav == uav)


@dataclass(frozen=True)
class Scenario:
    name: str
    steps: int
    period_s: float
    seed: int
    bounds: tuple[float, float, float, float]
    obstacles: tuple[Obstacle, ...]
    uavs: Uavs
    sensor: Sensor
    targets: Targets
    comms: Comms
    planner: PlannerSpec
    faults: Faults
    data: dict = field(repr=False, compare=False)  # the resolved document

    @property
    def area(self) -> Polygon:
        return box(*self.bounds)

    @property
    def free_space(self):
        """The area minus every building footprint: where a target can be."""
        blocked = shapely.union_all([o.footprint for o in self.obstacles])
        return self.area.difference(blocked) if self.obstacles else self.area

    def to_toml(self) -> str:
        """The resolved scenario, every default and drawn position written out."""
        return tomli_w.dumps(self.data)

    def to_readable_toml(self) -> str:
        """The resolved scenario as TOML for people: every array of numbers on one line.

        Reads back to the same document as :meth:`to_toml` (which the logs keep as is).
        """
        return readable_toml(self.data)


def _inline(value) -> str:
    """A TOML value on one line (tomli_w writes each number of an array on its own)."""
    if isinstance(value, list):
        return "[" + ", ".join(_inline(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_inline(v)}" for k, v in value.items()) + " }"
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def readable_toml(doc: dict) -> str:
    """``doc`` (a resolved scenario) as TOML with its arrays inline, one key a line."""
    lines: list[str] = []

    def table(name: str, t: dict) -> None:
        for k, v in t.items():
            if isinstance(v, dict):
                continue
            if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                continue
            lines.append(f"{k} = {_inline(v)}")
        for k, v in t.items():
            path = f"{name}.{k}" if name else k
            if isinstance(v, dict):
                lines.extend(["", f"[{path}]"])
                table(path, v)
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                for item in v:
                    lines.extend(["", f"[[{path}]]"])
                    table(path, item)

    table("", doc)
    return "\n".join(lines).lstrip("\n") + "\n"
