"""``Agent``: online grasp learning behind one API, for a physical bin-picking cell and the simulated loop.

A physical cell drives it with its own camera and robot; :func:`sslbench.online.run_online` drives the
PyBullet cell (:class:`sslbench.online.simcell.SimCell`) through the very same calls::

    from sslbench.logger import CameraInfo
    from sslbench.online import Agent

    agent = Agent.from_checkpoint("pretrain.pt", out="runs/cell-1", camera=CameraInfo(w, h, fx, fy, cx, cy, T),
                                  bounds=[[x0, x1], [y0, y1], [z0, z1]], resolution=128, variant="flexmatch",
                                  ssl={"tau_lb": 0.9, "soft": True, "contextual": True})
    agent.begin_bin(empty_color, empty_depth)     # the empty bin (the background); then fill the bin
    while agent.attempts_left and not bin_is_clear():
        g = agent.act(color, depth)               # Grasp: point (world, m), orientation (Euler), pixel, q, explored
        agent.observe(robot.execute(g))           # logged through the GraspLogger, added to the replay buffer
        agent.train()                             # train_steps_per_attempt steps (10) -- or start_training()
    agent.end_bin(cleared=bin_is_clear())         # one metrics.jsonl line; the bin's log is finished; saved
    agent.close()
    agent = Agent.resume("runs/cell-1")           # later, or after a crash

Frames: ``color`` uint8 (h, w, 3) and ``depth`` float metres (h, w) at the camera's size (OpenCV axes,
``CameraInfo.extrinsics`` camera-to-world). The heightmap is the one ingest makes
(:func:`sslbench.ingest.heightmap.project` and ``normals_from_height`` over ``bounds`` at ``pixel_size``
= the longer side of ``bounds`` / ``resolution``). The grasp: ``argmax Q`` over the inner bin with the
network's action there, except near this bin's failures since its last success (the failure taboo), and
with probability ``exploration.epsilon`` a random object pixel (:mod:`sslbench.online.policy`); its
``point`` is the pixel's centre at the observed height (world frame), ``orientation`` the Euler action
``(roll, pitch, yaw)`` whose cup travels along ``R @ (0, 0, -1)`` (:mod:`sslbench.geometry`). A cell
that cannot execute a grasp reports it as a failure (``observe(False, reason="unreachable")``) or drops
it with :meth:`Agent.cancel`.

Episodes: one bin is one episode. ``begin_bin`` takes the empty-bin frame (the logger's background) and
starts the bin's MCAP log ``RUN_DIR/logs/episode_XXXXX.mcap`` (written as ``.mcap.part`` until
``end_bin``); every observed attempt is logged with the frame it was chosen on, ``observe``'s keyword
arguments as extras. So a run is also a recorded dataset: ``sslbench ingest RUN_DIR/logs --out DATA``. A
bin has at most ``max_attempts_per_bin`` (15) attempts; ``end_bin(cleared)`` says whether it was
cleared (the bin completion rate counts it).

Learning: ``observe`` puts the attempt into the replay ring of ``replay_capacity`` (a reused slot's
FlexMatch memory is emptied: :meth:`sslbench.ssl.PseudoLabeler.forget`); ``train(steps)`` runs that many
steps of the shared :func:`sslbench.train.step.train_step` on batches drawn uniformly from the ring, or
``start_training(ratio=10)`` runs them on a background thread that keeps ``ratio`` steps per observed
attempt (the paper's asynchronous 10:1; the network is locked per step, so ``act`` waits at most one
step). Randomness: the exploration draws of bin ``i`` come from ``(seed, i)`` (the stream the simulator
gives a policy), the batches from ``(seed, 2)``, augmentation and actor samples from ``(seed, 3)``; with
``train`` called in a fixed order a seed fixes the run on CPU.

Run directory: ``agent.json`` (the setup: AgentConfig, camera, bounds, pixel size), ``checkpoint.pt``
(networks, optimizers, PseudoLabeler, replay buffer, metrics, generator states; also a model checkpoint
for ``load_policy``/``sslbench evaluate``), ``metrics.jsonl`` (one line per bin: SR and BCR over the
latest ``window`` bins, the bin's counts and mean losses), ``logs/``, ``journal/``. The checkpoint is
saved at every ``end_bin`` and by ``save()``. Until the next save the open bin's journal holds the
empty-bin frame and every observed attempt (frames, grasp, outcome, the exploration state, how many
training steps preceded it), written durably by ``observe`` before it returns. ``Agent.resume`` loads
the checkpoint and replays the journal: the attempts go back into the buffer, the recorded training
steps run again (on CPU the same numbers), and the bin's log is rewritten, so a crash loses at most an
attempt whose ``observe`` had not returned (a pending ``act``); the bin stays open and the cell goes on
where it stopped (``agent.bin_open``, ``agent.bin_attempts``).

Errors a caller can make (a frame of another size than the camera's, ``observe`` without a pending
``act``, ``act`` outside a bin, a second ``act`` before ``observe``, ...) raise one
:class:`sslbench.errors.UserError` naming the problem, and change nothing.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field

from sslbench.atomic import write_bytes, write_json, write_text
from sslbench.config import StrictModel, validate
from sslbench.errors import UserError
from sslbench.logger import CameraInfo
from sslbench.online.config import AGENT_RESUMABLE_CHANGES, AgentConfig
from sslbench.rundir import last_write

AGENT_FILE = "agent.json"
AGENT_FORMAT = "sslbench.agent"
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
LOGS = "logs"
JOURNAL = "journal"
RESUMED = "resumed.json"  # in a bin's journal: the time the bin had run at its latest resume
LOSS_KEYS = ("critic_loss", "actor_loss", "critic_loss_u", "actor_loss_u", "pseudo_label_fraction")
#: names GraspLogger.attempt takes itself; observe() extras may not use them
RESERVED_EXTRAS = ("color", "depth", "grasp_point", "orientation", "success", "pixel", "gt_q", "gt_action",
                   "stamp_ns", "score", "explored")
#: per-bin line keys end_bin() info may not replace
RESERVED_INFO = ("attempts", "successes", "cleared", "explored")


# -- setup -------------------------------------------------------------------------------------------

class CellInfo(StrictModel):
    """The cell an agent acts in: the heightmap geometry and what the GraspLogger records about it."""

    name: str = Field("robot-cell", description="the cell's name in the logs")
    camera: dict[str, Any] = Field(..., description="CameraInfo.to_dict(): intrinsics and 4x4 camera-to-world extrinsics")
    bounds: list[list[float]] = Field(..., description="[[x0,x1],[y0,y1],[z0,z1]] metres, world frame")
    pixel_size: float = Field(..., gt=0, description="heightmap cell size, metres")
    source: dict[str, Any] = Field(default_factory=lambda: {"kind": "robot"}, description="GraspLogger source")
    object_set: list[str] = Field(default_factory=list)
    noise: dict[str, Any] | None = None

    def camera_info(self) -> CameraInfo:
        return CameraInfo.from_dict(self.camera)

    def shape(self) -> tuple[int, int]:
        from sslbench.ingest.heightmap import heightmap_shape

        return heightmap_shape(self.bounds, self.pixel_size)


class AgentSetup(StrictModel):
    """``RUN_DIR/agent.json``: everything :meth:`Agent.resume` needs besides the checkpoint."""

    format: Literal["sslbench.agent"] = AGENT_FORMAT
    format_version: Literal[1] = 1
    run_uid: str = Field(..., description="part of the default episode ids, so two runs' episodes never collide")
    config: AgentConfig
    cell: CellInfo


@dataclass(frozen=True)
class Grasp:
    """One grasp to execute (world frame, :mod:`sslbench.geometry` conventions)."""

    point: np.ndarray  # (3,) metres: the heightmap pixel's centre at its observed height
    orientation: np.ndarray  # (3,) Euler (roll, pitch, yaw), radians, extrinsic x-y-z
    pixel: tuple[int, int]  # (row, col) in the heightmap
    q: float  # the network's success probability there
    explored: bool  # an epsilon-exploration sample rather than argmax Q


def resolve_network(cfg):
    """``cfg`` (AgentConfig or OnlineConfig) with the warm-start checkpoint's network filled in (a different
    one given is an error), and the checkpoint."""
    from sslbench.model.checkpoint import read_checkpoint
    from sslbench.train.config import NetworkConfig

    ckpt = read_checkpoint(cfg.init)
    net_cfg = validate(NetworkConfig, ckpt["network"], f"{cfg.init} network")
    if cfg.network is not None and cfg.network != net_cfg:
        raise UserError(f"network differs from the warm-start checkpoint {cfg.init}'s; leave network out")
    return cfg.model_copy(update={"network": net_cfg}), ckpt


def policy_rng(seed: int, index: int) -> np.random.Generator:
    """Bin ``index``'s exploration stream: the policy stream :func:`sslbench.sim.collect.play_episode`
    gives a policy in episode ``index`` (``episode_rng(seed, index).spawn(3)[1]``)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(index)]).spawn(3)[1])


def _seed(seed: int, stream: int) -> int:
    from sslbench.train.loop import epoch_seed

    return epoch_seed(seed, 0, stream)


def _json_able(value: Any, what: str) -> None:
    try:
        json.dumps(value)
    except (TypeError, ValueError) as exc:
        raise UserError(f"{what} must be JSON-able: {exc}") from None


def _count(value: Any, what: str) -> int:
    """``int(value)`` for a count argument; anything that is no number is a UserError naming ``what``."""
    try:
        return int(value)
    except (TypeError, ValueError):
        raise UserError(f"{what} takes a whole number, got {value!r}") from None


def _write_npz(path: Path, meta: dict, **arrays: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
    write_bytes(path, buf.getvalue())


def _read_npz(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta"])), {k: z[k] for k in z.files if k != "meta"}


def _save_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


# -- the agent ---------------------------------------------------------------------------------------

class Agent:
    """The online learner of one run directory; make one with :meth:`from_checkpoint`, :meth:`resume` or
    :meth:`open`. Not for use from several threads at once (its own background trainer aside)."""

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def from_checkpoint(cls, checkpoint: str | os.PathLike, *, out: str | os.PathLike, camera: CameraInfo, bounds,
                        resolution: int | None = None, pixel_size: float | None = None, variant: str | None = None,
                        cell: str = "robot-cell", object_set=(), source: dict | None = None,
                        noise: dict | None = None, **config: Any) -> "Agent":
        """A new run in ``out`` (a new or empty directory), warm-started from ``checkpoint``.

        ``resolution`` (heightmap cells along the longer side of ``bounds``; default: the checkpoint's
        training resolution, else 128) or ``pixel_size`` (metres) sets the heightmap. ``variant`` is
        ``ssl.variant`` ("on", "fixmatch", "flexmatch", "freematch"); every other keyword is an
        :class:`AgentConfig` field (``seed``, ``device``, ``ssl``, ``exploration``, ``optim``,
        ``replay_capacity``, ...), validated (an unknown key is a UserError naming it). ``cell``,
        ``object_set``, ``source`` and ``noise`` go into the logs' metadata."""
        out = Path(out)
        if (out / AGENT_FILE).exists():
            raise UserError(f"{out} already holds an agent run; continue it with Agent.resume({str(out)!r}) "
                            "or choose a new out")
        if out.exists() and (out.is_file() or any(out.iterdir())):
            raise UserError(f"{out} exists and is not an agent run directory; choose a new out")
        data = dict(config, init=str(checkpoint))
        if variant is not None:
            ssl = dict(data.get("ssl") or {})
            if ssl.get("variant", variant) != variant:
                raise UserError(f"variant={variant!r} and ssl.variant={ssl['variant']!r} disagree; give one")
            data["ssl"] = {**ssl, "variant": variant}
        cfg = validate(AgentConfig, data, where="Agent")
        cfg, init_ckpt = resolve_network(cfg)
        if not isinstance(camera, CameraInfo):
            raise UserError(f"camera must be an sslbench.logger.CameraInfo, got {type(camera).__name__}")
        b = np.asarray(bounds, dtype=np.float64)
        if pixel_size is not None and resolution is not None:
            raise UserError("give resolution or pixel_size, not both")
        if pixel_size is None:
            if resolution is None:
                trained = init_ckpt.get("resolution")
                resolution = int(max(trained)) if isinstance(trained, (list, tuple)) and trained else 128
            if int(resolution) < 2:
                raise UserError(f"resolution must be at least 2, got {resolution}")
            if b.shape != (3, 2):
                raise UserError(f"bounds must be [[x0,x1],[y0,y1],[z0,z1]], got {np.asarray(bounds).tolist()}")
            pixel_size = float(max(b[0, 1] - b[0, 0], b[1, 1] - b[1, 0]) / int(resolution))
        info = CellInfo(name=cell, camera=camera.to_dict(), bounds=b.tolist(), pixel_size=float(pixel_size),
                        source=dict(source or {"kind": "robot"}), object_set=list(object_set), noise=noise)
        info.shape()  # bounds and pixel size give a heightmap, or a UserError
        if info.source.get("kind") not in ("robot", "simulation"):
            raise UserError(f"source.kind must be 'robot' or 'simulation', got {info.source.get('kind')!r}")
        return cls.open(out, AgentSetup(run_uid=uuid.uuid4().hex[:8], config=cfg, cell=info), init_ckpt)

    @classmethod
    def resume(cls, run_dir: str | os.PathLike, *, device: str | None = None, threads: int | None = None) -> "Agent":
        """The agent of ``run_dir`` as it was at its latest observed attempt (checkpoint + journal)."""
        out = Path(run_dir)
        path = out / AGENT_FILE
        if not path.is_file():
            raise UserError(f"{out}: no agent run here (no {AGENT_FILE}); start one with Agent.from_checkpoint")
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            raise UserError(f"{path} is unreadable") from None
        setup = validate(AgentSetup, data, where=str(path))
        update = {k: v for k, v in (("device", device), ("threads", threads)) if v is not None}
        if update:  # validated like the rest (model_copy would not check them)
            cfg = validate(AgentConfig, {**setup.config.model_dump(), **update}, where="Agent.resume")
            setup = setup.model_copy(update={"config": cfg})
        return cls.open(out, setup)

    @classmethod
    def open(cls, out: str | os.PathLike, setup: AgentSetup, init_ckpt: dict | None = None) -> "Agent":
        """The agent of ``setup`` in ``out``: new, or resumed when ``out`` holds the same setup (its config
        may differ in ``device``, ``threads`` and ``init``). ``init_ckpt``: the warm start, already read."""
        out = Path(out)
        path = out / AGENT_FILE
        if path.exists():
            try:
                old = validate(AgentSetup, json.loads(path.read_text()), where=str(path))
            except json.JSONDecodeError:
                raise UserError(f"{path} is unreadable") from None
            a, b = old.config.model_dump(mode="json"), setup.config.model_dump(mode="json")
            for key in sorted(set(a) | set(b)):
                if key not in AGENT_RESUMABLE_CHANGES and a.get(key) != b.get(key):
                    raise UserError(f"{out} holds an agent run with a different {key!r}; use a new run directory")
            oc, nc = old.cell.model_dump(exclude={"source"}), setup.cell.model_dump(exclude={"source"})
            for key in sorted(oc):
                if oc[key] != nc[key]:
                    raise UserError(f"{out} holds an agent run of a cell with a different {key!r}; "
                                    "use a new run directory")
            setup = setup.model_copy(update={"run_uid": old.run_uid})
        new = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
        try:
            agent = cls(out, setup, init_ckpt)
        except BaseException:
            if new and not any(out.iterdir()):
                out.rmdir()  # a run that could not start leaves nothing behind
            raise
        write_json(path, setup.model_dump(mode="json"))  # only once the agent is built
        return agent

    def __init__(self, out: Path, setup: AgentSetup, init_ckpt: dict | None = None):
        """Use :meth:`from_checkpoint`, :meth:`resume` or :meth:`open`."""
        from sslbench.model.checkpoint import Policy, build_model, read_checkpoint
        from sslbench.model.convsac import ConvSAC
        from sslbench.online.buffer import ReplayBuffer
        from sslbench.online.metrics import TrailingMetrics
        from sslbench.online.policy import OnlinePolicy
        from sslbench.train.loop import resolve_device
        from sslbench.train.step import Learner

        self.out, self.setup = Path(out), setup
        cfg = setup.config
        if cfg.network is None:
            cfg, init_ckpt = resolve_network(cfg)
            self.setup = setup = setup.model_copy(update={"config": cfg})
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        self.camera = setup.cell.camera_info()
        self.bounds = np.asarray(setup.cell.bounds, dtype=np.float64)
        self.pixel_size = float(setup.cell.pixel_size)
        self.shape = setup.cell.shape()
        ckpt_path = self.out / CHECKPOINT
        saved = read_checkpoint(ckpt_path, self.device) if ckpt_path.exists() else None

        torch.manual_seed(cfg.seed)  # module initialisation only; the run itself uses explicit generators
        net = ConvSAC(cfg.network).to(self.device)
        if saved is None:
            init_ckpt = init_ckpt if init_ckpt is not None else read_checkpoint(cfg.init)
            net.load_state_dict(build_model(init_ckpt, "ema").state_dict())
        self.learner = Learner.create(cfg.train_config(str(self.out / "dataset")), net, self.shape,
                                      cfg.replay_capacity)
        self.buffer = ReplayBuffer(cfg.replay_capacity, self.shape, self.device)
        self.metrics = TrailingMetrics(window=cfg.window)
        self._sample_gen = torch.Generator().manual_seed(_seed(cfg.seed, 2))
        self._step_gen = torch.Generator(device=self.device).manual_seed(_seed(cfg.seed, 3))
        #: the finished bins: what result.json and the report read
        self.state: dict[str, Any] = {"bins_done": 0, "history": [], "wall_time_s": 0.0, "train_steps": 0,
                                      "status": "ok", "reason": None}
        self._reset_period()
        self._bin: dict[str, Any] | None = None  # the open bin
        self._rng: np.random.Generator | None = None  # its exploration stream
        self._pending: dict[str, Any] | None = None  # the latest act() until its observe()
        self._log = None
        self._lock = threading.RLock()  # the networks, the buffer, the generators
        self._wake = threading.Condition(self._lock)
        self._trainer: _Trainer | None = None
        self._dirty = False
        acting = self.learner.ema if cfg.policy_net == "ema" else self.learner.net
        self.policy = OnlinePolicy(Policy(acting, self.device), cfg.exploration)
        self.learner.net.train()
        if saved is not None:
            self._load(saved)
            self._dirty = False
        self._recover()

    def _observed(self) -> int:
        """Attempts observed in this run so far."""
        return self.metrics.steps + (len(self._bin["attempts"]) if self._bin is not None else 0)

    def _reset_period(self) -> None:
        """Counters of the bin in progress (training steps since the previous end_bin count towards it)."""
        self._period = {"steps": 0, "sums": torch.zeros(len(LOSS_KEYS), device=self.device),
                        "anchor": torch.zeros((), device=self.device),
                        "nonfinite": torch.zeros((), dtype=torch.bool, device=self.device)}

    # -- properties -----------------------------------------------------------------------------
    @property
    def bins_done(self) -> int:
        return int(self.state["bins_done"])

    @property
    def bin_open(self) -> bool:
        return self._bin is not None

    @property
    def attempts_left(self) -> int:
        """Attempts the open bin may still have (``max_attempts_per_bin`` when none is open)."""
        n = len(self._bin["attempts"]) if self._bin is not None else 0
        return self.cfg.max_attempts_per_bin - n

    @property
    def bin_attempts(self) -> list[tuple[Grasp, bool]]:
        """The open bin's observed attempts, in order: (grasp, success)."""
        if self._bin is None:
            return []
        return [(Grasp(np.asarray(a["point"]), np.asarray(a["orientation"]), tuple(a["pixel"]), a["q"],
                       a["explored"]), a["success"]) for a in self._bin["attempts"]]

    @property
    def status(self) -> str:
        """"ok", or "diverged" once a bin had a non-finite loss (training stops; acting goes on)."""
        return self.state["status"]

    @property
    def train_steps(self) -> int:
        return int(self.state["train_steps"]) + int(self._period["steps"])

    @property
    def history(self) -> list[dict]:
        """The metrics.jsonl lines (one per finished bin)."""
        return list(self.state["history"])

    def log_path(self, index: int) -> Path:
        return self.out / LOGS / f"episode_{index:05d}.mcap"

    def _journal(self, index: int | None = None) -> Path:
        return self.out / JOURNAL / f"bin_{self.bins_done if index is None else index:05d}"

    # -- the episode ----------------------------------------------------------------------------
    def begin_bin(self, empty_color, empty_depth, *, episode_id: str | None = None,
                  scene_seed: int | None = None) -> str:
        """Start the next bin with the frame of the empty bin; returns its episode id."""
        self._check_trainer()
        if self._bin is not None:
            raise UserError(f"bin {self._bin['index']} is open; call end_bin() first")
        color, depth = self._frame(empty_color, empty_depth, "begin_bin")
        index = self.bins_done
        meta = {"index": index, "episode_id": str(episode_id or f"{self.setup.cell.name}-{self.setup.run_uid}-b{index:05d}"),
                "scene_seed": None if scene_seed is None else int(scene_seed), "stamp_ns": time.time_ns(),
                "time": time.time(), "steps_before": int(self._period["steps"])}
        _write_npz(self._journal() / "begin.npz", meta, color=color, depth=depth)
        self._open_bin(meta)
        self._open_log(color, depth)
        return meta["episode_id"]

    def act(self, color, depth) -> Grasp:
        """The grasp to execute on this frame (the bin as it is now)."""
        self._check_trainer()
        if self._bin is None:
            raise UserError("act() outside a bin; call begin_bin(empty_color, empty_depth) first")
        if self._pending is not None:
            raise UserError("an act() is pending; report its outcome with observe(success) or drop it with cancel()")
        if self.attempts_left <= 0:
            raise UserError(f"bin {self._bin['index']} has had its {self.cfg.max_attempts_per_bin} attempts "
                            "(max_attempts_per_bin); call end_bin()")
        color, depth = self._frame(color, depth, "act")
        stamp = time.time_ns()
        obs = self._observation(color, depth)
        rng_before = self._rng.bit_generator.state
        with self._lock:
            choice = self.policy(obs, self._rng)
        from sslbench.geometry import pixel_to_world

        r, c = int(choice.pixel[0]), int(choice.pixel[1])
        xy = pixel_to_world(np.asarray((r, c)), self.bounds, self.pixel_size)
        point = np.array([xy[0], xy[1], self.bounds[2, 0] + obs.height[r, c]])
        grasp = Grasp(point, np.asarray(choice.euler, dtype=np.float64), (r, c), float(choice.score),
                      bool(choice.explored))
        self._pending = {"color": color, "depth": depth, "obs": obs, "grasp": grasp, "stamp_ns": stamp,
                         "rng": json.dumps(self._rng.bit_generator.state), "rng_before": rng_before}
        return grasp

    def cancel(self) -> None:
        """Drop the pending act() (a grasp the cell did not execute); nothing is logged or learned."""
        if self._pending is None:
            raise UserError("cancel() without a pending act()")
        self._rng.bit_generator.state = self._pending["rng_before"]  # as if the act() had not happened
        self._pending = None

    def observe(self, success: bool, **extras: Any) -> None:
        """The outcome of the pending act(): logged with its frame (``extras`` as JSON fields of the attempt),
        added to the replay buffer, written to the journal (it survives a crash from here on)."""
        self._check_trainer()
        if self._pending is None:
            raise UserError("observe() without a pending act(); call act(color, depth) first")
        if not (isinstance(success, (bool, np.bool_)) or (isinstance(success, (int, np.integer)) and success in (0, 1))):
            raise UserError(f"observe(success) takes a bool, got {success!r}")
        bad = sorted(set(extras) & set(RESERVED_EXTRAS))
        if bad:
            raise UserError(f"observe(): extra field {bad[0]!r} is reserved; use another name")
        _json_able(extras, "observe() extras")
        p = self._pending
        g: Grasp = p["grasp"]
        k = len(self._bin["attempts"])
        meta = {"index": k, "pixel": list(g.pixel), "point": [float(v) for v in g.point],
                "orientation": [float(v) for v in g.orientation], "q": g.q, "explored": g.explored,
                "success": bool(success), "extras": extras, "stamp_ns": p["stamp_ns"], "rng": p["rng"],
                "steps_before": int(self._period["steps"])}
        _write_npz(self._journal() / f"attempt_{k:03d}.npz", meta, color=p["color"], depth=p["depth"])
        self._pending = None
        self._apply_attempt(p["obs"], meta)
        self._log_attempt(p["color"], p["depth"], meta)
        with self._wake:
            self._wake.notify_all()

    def end_bin(self, cleared: bool, **info: Any) -> dict:
        """Finish the open bin (``cleared``: no object left); ``info`` goes into its metrics line as
        ``bin_<key>``. Writes the line, finishes the bin's log, saves the checkpoint; returns the line."""
        self._check_trainer()
        if self._bin is None:
            raise UserError("end_bin() without begin_bin()")
        if self._pending is not None:
            raise UserError("an act() is pending; observe(success) or cancel() it before end_bin()")
        bad = sorted(set(info) & set(RESERVED_INFO))
        if bad:
            raise UserError(f"end_bin(): info key {bad[0]!r} is reserved; use another name")
        _json_able(info, "end_bin() info")
        write_json(self._journal() / "end.json", {"cleared": bool(cleared), "info": info})
        return self._finish_bin(bool(cleared), info)

    # -- learning -------------------------------------------------------------------------------
    def train(self, steps: int | None = None) -> int:
        """Run ``steps`` training steps now (default ``train_steps_per_attempt``); returns how many ran
        (none while the buffer is empty or after divergence)."""
        self._check_trainer()
        if self._trainer is not None:
            raise UserError("background training is running; stop_training() first")
        n = self.cfg.train_steps_per_attempt if steps is None else _count(steps, "train(steps)")
        if n < 0:
            raise UserError(f"train(steps) takes a number >= 0, got {steps}")
        if n == 0 or len(self.buffer) == 0 or self.status != "ok":
            return 0
        # journaled before it runs: a resume completes a call that a crash interrupted
        write_json(self._journal() / "steps.json", {"steps": int(self._period["steps"]) + n})
        self._train(n)
        return n

    def start_training(self, ratio: int | None = None) -> None:
        """Train on a background thread, ``ratio`` steps (default ``train_steps_per_attempt``) per attempt
        observed from now on, as soon as each is observed; the thread waits when it is ahead."""
        if self._trainer is not None:
            raise UserError("background training is already running")
        ratio = self.cfg.train_steps_per_attempt if ratio is None else _count(ratio, "start_training(ratio)")
        if ratio < 1:
            raise UserError(f"start_training(ratio) takes a number >= 1, got {ratio}")
        self._trainer = _Trainer(self, ratio)
        self._trainer.start()

    def stop_training(self, finish: bool = True) -> int:
        """Stop the background thread (``finish``: after the steps it still owes); returns its step count."""
        t = self._trainer
        if t is None:
            return 0
        with self._wake:
            t.stopping, t.finish = True, finish
            self._wake.notify_all()
        t.join()
        self._trainer = None
        if self._bin is not None or self._period["steps"]:
            write_json(self._journal() / "steps.json", {"steps": int(self._period["steps"])})
        if t.error is not None:
            raise RuntimeError(f"background training failed: {t.error!r}") from t.error
        return t.done

    def save(self) -> None:
        """Write ``checkpoint.pt`` (atomically) and ``metrics.jsonl``; a pending act() is not part of it."""
        with self._lock:
            data = _save_bytes(self._payload())
        write_bytes(self.out / CHECKPOINT, data)
        write_text(self.out / METRICS, "".join(json.dumps(h) + "\n" for h in self.state["history"]))
        self._dirty = False

    def close(self, save: bool = True) -> None:
        """Stop background training, save (``save`` and anything new), close the open bin's log file (the
        bin stays open: a resume continues it)."""
        error = None
        if self._trainer is not None:
            try:
                self.stop_training(finish=save)
            except RuntimeError as exc:
                error = exc
        if save and self._dirty and error is None:
            self.save()
        if self._log is not None:
            self._log.close()
            self._log = None
        if error is not None:
            raise error

    def __enter__(self) -> "Agent":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(save=exc_type is None)

    # -- internals: frames ----------------------------------------------------------------------
    def _frame(self, color, depth, what: str) -> tuple[np.ndarray, np.ndarray]:
        color, depth = np.asarray(color), np.asarray(depth)
        want = (self.camera.height, self.camera.width)
        if color.shape != want + (3,) or color.dtype != np.uint8:
            raise UserError(f"{what}: color must be uint8 {want + (3,)} (the camera's size), "
                            f"got {color.dtype} {color.shape}")
        if depth.shape != want or depth.dtype.kind != "f":
            raise UserError(f"{what}: depth must be float metres {want} (the camera's size), "
                            f"got {depth.dtype} {depth.shape}")
        if not np.isfinite(depth).any():
            raise UserError(f"{what}: depth has no finite value (all NaN or inf); check the depth camera")
        return np.ascontiguousarray(color), np.ascontiguousarray(depth, dtype=np.float32)

    def _observation(self, color: np.ndarray, depth: np.ndarray):
        """The heightmap state, by ingest's projection (as :func:`sslbench.sim.collect.observe`)."""
        from sslbench.ingest.heightmap import normals_from_height, project
        from sslbench.sim.policies import Observation

        color_hm, height_hm = project(color, depth, self.camera.intrinsics, self.camera.extrinsics, self.bounds,
                                      self.pixel_size)
        return Observation(color_hm, height_hm, normals_from_height(height_hm, self.pixel_size), self.pixel_size)

    # -- internals: bins and attempts -----------------------------------------------------------
    def _open_bin(self, meta: dict) -> None:
        self._bin = {**meta, "attempts": [], "rng": None}  # rng: the stream's state after the latest observed act
        self._rng = policy_rng(self.cfg.seed, meta["index"])
        self.policy.reset()
        self._dirty = True

    def _open_log(self, color: np.ndarray, depth: np.ndarray) -> None:
        from sslbench.logger import GraspLogger

        c = self.setup.cell
        part = self.log_path(self._bin["index"]).with_suffix(".mcap.part")
        part.parent.mkdir(parents=True, exist_ok=True)
        self._log = GraspLogger(part, camera=self.camera, cell=c.name, source=c.source, object_set=c.object_set,
                                bounds=self.bounds, pixel_size=self.pixel_size, noise=c.noise, overwrite=True)
        self._log.begin_episode(color, depth, episode_id=self._bin["episode_id"], scene_seed=self._bin["scene_seed"],
                                stamp_ns=self._bin["stamp_ns"])

    def _log_attempt(self, color: np.ndarray, depth: np.ndarray, meta: dict) -> None:
        self._log.attempt(color, depth, meta["point"], meta["orientation"], meta["success"], pixel=meta["pixel"],
                          stamp_ns=meta["stamp_ns"], score=round(float(meta["q"]), 6), explored=meta["explored"],
                          **meta["extras"])

    def _apply_attempt(self, obs, meta: dict) -> None:
        """The attempt's effect on the learner's side: replay buffer, the taboo, the bin's counts."""
        from sslbench.model.checkpoint import state_from_arrays

        state = state_from_arrays(obs.color, obs.height, obs.normals)[0]
        with self._lock:
            reused = len(self.buffer) == self.buffer.capacity
            slot = self.buffer.add(state, meta["pixel"], meta["orientation"], 1.0 if meta["success"] else 0.0)
            if reused and self.learner.labeler is not None:
                self.learner.labeler.forget([slot])  # the new attempt starts with an empty FlexMatch memory
            self.policy.record(tuple(meta["pixel"]), bool(meta["success"]))
            self._rng.bit_generator.state = json.loads(meta["rng"])
            self._bin["rng"] = meta["rng"]
            self._bin["attempts"].append({k: v for k, v in meta.items() if k != "rng"})
            self._dirty = True

    def _finish_bin(self, cleared: bool, info: dict) -> dict:
        with self._lock:
            return self._finish_bin_locked(cleared, info)

    def _finish_bin_locked(self, cleared: bool, info: dict) -> dict:
        b = self._bin
        index, attempts = b["index"], b["attempts"]
        path = self.log_path(index)
        self._log.end_episode()
        self._log.close()
        self._log = None
        os.replace(path.with_suffix(".mcap.part"), path)
        successes = sum(bool(a["success"]) for a in attempts)
        explored = sum(bool(a["explored"]) for a in attempts)
        wall = max(time.time() - b["time"], 0.0)
        reasons = Counter(a["extras"]["reason"] for a in attempts if "reason" in a["extras"])
        write_json(path.with_suffix(".json"), {"index": index, "episode_id": b["episode_id"], "attempts": len(attempts),
                                               "successes": successes, "cleared": cleared, **info,
                                               **({"reasons": dict(reasons)} if reasons else {}),
                                               "wall_time_s": round(wall, 4)})
        snap = self.metrics.add_bin(len(attempts), successes, cleared)
        steps = int(self._period["steps"])
        means = (self._period["sums"] / max(steps, 1)).tolist() if steps else [None] * len(LOSS_KEYS)
        s = self.state
        s["bins_done"] = index + 1
        s["train_steps"] += steps
        s["wall_time_s"] += wall
        line = {**snap, "bin": index, "bin_attempts": len(attempts), "bin_successes": successes,
                "bin_cleared": cleared, **{f"bin_{k}": v for k, v in info.items()}, "bin_explored": explored,
                "train_steps": s["train_steps"],
                **{k: (v if v is None or math.isfinite(v) else None) for k, v in zip(LOSS_KEYS, means)}}
        if self.learner.anchor is not None:  # L^a (before its weight), only for an anchored run
            anchor = float(self._period["anchor"]) / steps if steps else None
            line["anchor_loss"] = anchor if anchor is None or math.isfinite(anchor) else None
        line["wall_time_s"] = round(s["wall_time_s"], 3)
        if self.cfg.ssl.variant == "on":
            line["pseudo_label_fraction"] = None
        s["history"].append(line)
        if s["status"] == "ok" and (bool(self._period["nonfinite"]) or
                                    not all(v is None or math.isfinite(v) for v in means)):
            s["status"], s["reason"] = "diverged", f"non-finite loss in bin {index + 1}"
        self._bin, self._rng = None, None
        self._reset_period()
        self.policy.reset()
        self.save()
        shutil.rmtree(self._journal(index), ignore_errors=True)
        return line

    # -- internals: training ----------------------------------------------------------------------
    def _train(self, n: int) -> None:
        from sslbench.train.step import train_step

        bsz = self.cfg.optim.batch_size
        for _ in range(n):
            with self._lock:
                stats = train_step(self.learner, self.buffer.sample(bsz, self._sample_gen), self._step_gen)
                self._period["sums"] += torch.stack([stats[k] for k in LOSS_KEYS])
                if "anchor_loss" in stats:
                    self._period["anchor"] += stats["anchor_loss"]
                self._period["nonfinite"] |= stats["nonfinite"]
                self._period["steps"] += 1
                self._dirty = True

    def _check_trainer(self) -> None:
        t = self._trainer
        if t is not None and t.error is not None:
            self._trainer = None
            raise RuntimeError(f"background training failed: {t.error!r}") from t.error

    # -- internals: checkpoint and journal --------------------------------------------------------
    def _payload(self) -> dict:
        from sslbench.model.checkpoint import FORMAT, FORMAT_VERSION

        b = None
        if self._bin is not None:
            b = json.dumps({**self._bin, "failed": [list(x) for x in self.policy.failed]})
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "network": self.cfg.network.model_dump(mode="json"),
                "resolution": list(self.shape), **self.learner.state_dict(), "buffer": self.buffer.state_dict(),
                "metrics": self.metrics.state_dict(), "sample_gen": self._sample_gen.get_state(),
                "step_gen": self._step_gen.get_state(), "state": self.state,
                "config": self.cfg.model_dump(mode="json"),
                "agent": {"bin": b, "period_steps": int(self._period["steps"]), "period_sums": self._period["sums"],
                          "period_nonfinite": self._period["nonfinite"], "period_anchor": self._period["anchor"]}}

    def _load(self, ck: dict) -> None:
        from sslbench.online.metrics import TrailingMetrics

        self.learner.load_state_dict(ck)
        self.buffer.load_state_dict(ck["buffer"])
        self.metrics = TrailingMetrics.from_state_dict(ck["metrics"])
        self._sample_gen.set_state(ck["sample_gen"].cpu())
        self._step_gen.set_state(ck["step_gen"].cpu())
        self.state = dict(ck["state"])
        self.state["history"] = list(self.state["history"])
        agent = ck.get("agent") or {}
        if agent:
            anchor = agent.get("period_anchor")  # absent from checkpoints made before anchor_loss was logged
            self._period = {"steps": int(agent["period_steps"]), "sums": agent["period_sums"].to(self.device),
                            "anchor": (anchor if anchor is not None else torch.zeros(())).to(self.device),
                            "nonfinite": agent["period_nonfinite"].to(self.device)}
        if agent.get("bin"):
            b = json.loads(agent["bin"])
            failed = b.pop("failed")
            self._open_bin({k: v for k, v in b.items() if k not in ("attempts", "rng")})
            self._bin.update(attempts=b["attempts"], rng=b["rng"])
            self.policy.failed = [tuple(x) for x in failed]
            if b["rng"] is not None:
                self._rng.bit_generator.state = json.loads(b["rng"])

    def _recover(self) -> None:
        """Replay the journal of the bin in progress onto the checkpoint's state; drop finished ones."""
        root = self.out / JOURNAL
        if root.is_dir():
            for d in sorted(root.iterdir()):
                if d.name.startswith("bin_") and d.name[4:].isdigit() and int(d.name[4:]) < self.bins_done:
                    shutil.rmtree(d, ignore_errors=True)  # finished and saved; its removal was interrupted
        j = self._journal()
        steps_file, begin = j / "steps.json", j / "begin.npz"
        total = json.loads(steps_file.read_text())["steps"] if steps_file.exists() else 0
        if self._bin is not None and not begin.exists():
            raise UserError(f"{self.out}: bin {self._bin['index']} is open in the checkpoint but its journal "
                            f"{begin} is missing")
        if begin.exists():
            meta, frames = _read_npz(begin)
            if self._bin is None:
                self._train_to(meta["steps_before"])
                self._open_bin(meta)
            elapsed = self._bin_time_before(j)
            self._open_log(frames["color"], frames["depth"])
            k = 0
            while (j / f"attempt_{k:03d}.npz").exists():
                meta, frames = _read_npz(j / f"attempt_{k:03d}.npz")
                if k >= len(self._bin["attempts"]):
                    self._train_to(meta["steps_before"])
                    self._apply_attempt(self._observation(frames["color"], frames["depth"]), meta)
                self._log_attempt(frames["color"], frames["depth"], meta)
                k += 1
        self._train_to(total)
        if begin.exists():  # the bin's time goes on from here: the time the run was down, or replaying, is not its
            self._bin["time"] = time.time() - elapsed
            if (j / "end.json").exists():  # it had ended: finish it (which removes the journal)
                end = json.loads((j / "end.json").read_text())
                self._finish_bin(bool(end["cleared"]), dict(end["info"]))
            else:  # a second stop in this bin must not count this down time again
                write_json(j / RESUMED, {"elapsed_s": elapsed})
        write_text(self.out / METRICS, "".join(json.dumps(h) + "\n" for h in self.state["history"]))

    @staticmethod
    def _bin_time_before(j: Path) -> float:
        """The time the bin in progress had run when its process stopped: from its journal's start (``begin.npz``,
        or the latest resume's ``resumed.json``) to the journal's latest entry, on the file system's clock."""
        latest = last_write(j.iterdir(), default=(j / "begin.npz").stat().st_mtime)
        if (j / RESUMED).exists():
            before = float(json.loads((j / RESUMED).read_text())["elapsed_s"])
            return before + max(latest - (j / RESUMED).stat().st_mtime, 0.0)
        return max(latest - (j / "begin.npz").stat().st_mtime, 0.0)

    def _train_to(self, steps: int) -> None:
        """Run the training steps the journal recorded up to this point (a resume's replay)."""
        missing = int(steps) - int(self._period["steps"])
        if missing > 0 and len(self.buffer) > 0 and self.status == "ok":
            self._train(missing)


class _Trainer(threading.Thread):
    """The background trainer: ``ratio`` steps per attempt observed since it started."""

    def __init__(self, agent: Agent, ratio: int):
        super().__init__(name="sslbench-agent-trainer", daemon=True)
        self.agent, self.ratio = agent, ratio
        self.start_attempts = agent._observed()
        self.done = 0
        self.stopping, self.finish = False, True
        self.error: BaseException | None = None

    def owed(self) -> int:
        return self.ratio * (self.agent._observed() - self.start_attempts) - self.done

    def run(self) -> None:
        a = self.agent
        try:
            while True:
                with a._wake:
                    while not self.stopping and (self.owed() <= 0 or a.status != "ok"):
                        a._wake.wait()
                    if self.stopping and (not self.finish or self.owed() <= 0 or a.status != "ok"):
                        return
                a._train(1)
                self.done += 1
        except BaseException as exc:  # reported to the caller by the agent's next call
            self.error = exc
