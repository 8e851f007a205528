"""Online grasp learning on a bin-picking cell with ``sslbench.online.Agent``, here against a stand-in cell.

The stand-in is the PyBullet simulator behind the plain interface a physical cell offers::

    capture() -> (color uint8 (h, w, 3), depth float32 metres (h, w))   # the RGB-D camera
    execute(grasp) -> bool                                               # the robot: did the object lift?
    is_clear() -> bool                                                   # no object left in the bin

and the operator's part (``empty_bin``: the bin is empty; ``fill_bin``: objects are poured in). For a real
cell, replace ``StandInCell`` with your camera and robot: give the agent your camera's ``CameraInfo``
(intrinsics, camera-to-world extrinsics) and the workspace bounds; ``run`` below stays as it is. A grasp
is ``grasp.point`` (world, metres) approached along ``R(grasp.orientation) @ (0, 0, -1)``.

    python examples/robot_cell.py --checkpoint runs/online-pretrain/pretrain.pt --out runs/cell-demo --bins 3

Rerun the same command to continue (a larger ``--bins`` extends the run). After a crash the agent
continues the bin it was in, with every attempt observed before the crash (a real bin is still as the
robot left it; the stand-in rebuilds it by executing those grasps again). ``--crash-after-act N`` kills
the process right after its N-th ``act``, before the grasp is executed, to try that out. Every attempt is
in ``RUN_DIR/logs``: ``sslbench ingest RUN_DIR/logs --out DATA --resolution R`` makes a dataset of it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

#: the paper's four online variants (Table II) as sslbench SSL settings
VARIANTS = {
    "on": {"variant": "on"},
    "fixmatch": {"variant": "fixmatch", "tau": 0.95},
    "flexmatch": {"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.9},
    "flexmatch-soft-ctx": {"variant": "flexmatch", "tau": 0.95, "tau_lb": 0.9, "soft": True, "contextual": True},
}


class StandInCell:
    """The simulated cell with the interface of a physical one (one :class:`sslbench.online.SimCell` per bin)."""

    def __init__(self, seed: int = 0, resolution: int = 128, objects: str = "10-12", camera=(320, 240),
                 robot: str = "floating", noise: bool = False):
        from sslbench.config import validate
        from sslbench.sim import camera as cam_mod
        from sslbench.sim import cell as cell_mod
        from sslbench.sim.collect import CollectConfig

        self.settings = validate(CollectConfig, {
            "out": "unused", "attempts": 1, "scene_set": "online", "objects": objects, "resolution": resolution,
            "seed": seed, "camera_width": camera[0], "camera_height": camera[1], "robot": robot, "noise": noise,
            "ground_truth": False, "cell_name": "stand-in"}, where="stand-in cell")
        self.camera = cam_mod.make_camera(camera[0], camera[1])  # an sslbench.logger.CameraInfo
        self.bounds = cell_mod.bin_bounds()  # [[x0, x1], [y0, y1], [z0, z1]], metres
        self._bin = None

    # the operator
    def empty_bin(self, index: int) -> None:
        """An empty bin; ``index`` picks the objects the operator will pour in (so a rerun gets the same)."""
        from sslbench.online import SimCell

        self.close()
        self._bin = SimCell(self.settings, index)

    def fill_bin(self) -> None:
        self._bin.fill()

    # the camera and the robot
    def capture(self):
        return self._bin.capture()

    def execute(self, grasp) -> bool:
        return self._bin.execute(grasp)

    def extras(self) -> dict:
        """What the robot knows about the latest grasp (logged with the attempt)."""
        return self._bin.extras()

    def is_clear(self) -> bool:
        return self._bin.is_clear()

    def rebuild(self, attempts) -> None:
        """Stand-in only: after a crash, make the freshly filled bin as the observed attempts left it."""
        self._bin.restore(attempts)

    def close(self) -> None:
        if self._bin is not None:
            self._bin.close()
            self._bin = None


def run(args: argparse.Namespace) -> dict:
    from sslbench.online import Agent

    out = Path(args.out)
    width, height = (int(v) for v in args.camera.lower().split("x"))
    cell = StandInCell(seed=args.seed, resolution=args.resolution, objects=args.objects, camera=(width, height),
                       robot=args.robot)
    if (out / "agent.json").exists():
        agent = Agent.resume(out)
    else:
        scale = args.resolution / 128  # the paper's augmentation shifts (10 / 30 px) are for 128x128 heightmaps
        agent = Agent.from_checkpoint(
            args.checkpoint, out=out, camera=cell.camera, bounds=cell.bounds, resolution=args.resolution,
            variant=VARIANTS[args.variant]["variant"], ssl=VARIANTS[args.variant], seed=args.seed, cell="stand-in",
            max_attempts_per_bin=args.max_attempts, train_steps_per_attempt=args.train_steps,
            replay_capacity=args.replay, exploration={"epsilon": args.epsilon},
            augment={"weak_shift_px": 10 * scale, "strong_shift_px": 30 * scale})
    acts = 0
    try:
        with agent:
            if args.background:
                agent.start_training()  # train_steps_per_attempt steps per attempt, on a thread
            for index in range(agent.bins_done, args.bins):
                cell.empty_bin(index)
                empty_color, empty_depth = cell.capture()
                if agent.bin_open:  # resumed inside this bin
                    cell.fill_bin()
                    cell.rebuild(agent.bin_attempts)
                else:
                    agent.begin_bin(empty_color, empty_depth)
                    cell.fill_bin()
                while agent.attempts_left > 0 and not cell.is_clear():
                    grasp = agent.act(*cell.capture())
                    acts += 1
                    if acts == args.crash_after_act:
                        os._exit(3)  # a crash: the grasp was chosen, not executed
                    agent.observe(cell.execute(grasp), **cell.extras())
                    if not args.background:
                        agent.train()
                line = agent.end_bin(cleared=cell.is_clear())
                print(f"bin {index}: {line['bin_successes']}/{line['bin_attempts']} picked, "
                      f"{'cleared' if line['bin_cleared'] else 'not cleared'}; trailing SR "
                      f"{line['trailing_success_rate']:.0%} BCR {line['trailing_bin_completion_rate']:.0%}")
    finally:
        cell.close()
    return {"bins": agent.bins_done, "status": agent.status, "train_steps": agent.train_steps,
            "success_rate": agent.metrics.success_rate(), "bin_completion_rate": agent.metrics.bin_completion_rate()}


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="warm-start checkpoint (sslbench pretrain); not needed to continue a run")
    p.add_argument("--out", required=True, help="the run directory")
    p.add_argument("--bins", type=int, default=3)
    p.add_argument("--variant", choices=sorted(VARIANTS), default="flexmatch-soft-ctx")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resolution", type=int, default=32, help="heightmap cells per side (the checkpoint's)")
    p.add_argument("--camera", default="160x120", help="WIDTHxHEIGHT of the stand-in camera")
    p.add_argument("--objects", default="10-12", help="objects per bin, N or LO-HI")
    p.add_argument("--robot", choices=["floating", "panda"], default="floating")
    p.add_argument("--max-attempts", type=int, default=15, help="attempts per bin at most")
    p.add_argument("--train-steps", type=int, default=10, help="training steps per attempt")
    p.add_argument("--replay", type=int, default=500, help="replay buffer capacity")
    p.add_argument("--epsilon", type=float, default=0.05, help="exploration probability")
    p.add_argument("--background", action="store_true", help="train on a background thread (not deterministic)")
    p.add_argument("--crash-after-act", type=int, default=0, metavar="N", help="die after the N-th act (a demo)")
    args = p.parse_args(argv)
    if not (Path(args.out) / "agent.json").exists() and not args.checkpoint:
        p.error("--checkpoint is needed to start a run")
    return args


def main(argv: list[str] | None = None) -> int:
    from sslbench.errors import UserError

    try:
        summary = run(parse(argv))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{summary['bins']} bins, SR {summary['success_rate']:.0%}, BCR {summary['bin_completion_rate']:.0%}, "
          f"{summary['train_steps']} training steps ({summary['status']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
