"""``SimCell``: one bin of the PyBullet cell behind the interface of a physical one.

A physical cell offers a camera and a robot; this one offers the same to :class:`sslbench.online.Agent`::

    cell = SimCell(collect_cfg, index)          # bin `index`: its scene and its noise come from (seed, index)
    empty = cell.capture()                      # (color uint8 (h,w,3), depth float32 metres (h,w))
    cell.fill()                                 # the operator pours the objects in
    ok = cell.execute(grasp)                    # -> bool; cell.extras(): object, reason, contact, objects left
    cell.is_clear()

The draws happen in the order of :func:`sslbench.sim.collect.play_episode` (scene, then per frame the
depth noise; the policy stream is the agent's, from the same seed), so the online loop sees the bins a
collection or an evaluation with the same settings sees. ``robot="panda"`` in the settings loads the
Franka Panda that must reach each grasp (:mod:`sslbench.sim.panda`). :meth:`restore` rebuilds a bin that
a crashed process had half picked by executing its observed grasps again (the simulation is
deterministic); a physical bin needs nothing of the kind.
"""

from __future__ import annotations

import numpy as np


class SimCell:
    def __init__(self, cfg, index: int):
        """``cfg``: a :class:`sslbench.sim.collect.CollectConfig` (scene set, objects, resolution, camera,
        noise, suction, robot, seed); ``index``: the bin."""
        from sslbench.sim import camera as cam_mod
        from sslbench.sim import cell as cell_mod
        from sslbench.sim.collect import episode_rng
        from sslbench.sim.panda import load_panda

        self.cfg, self.index = cfg, int(index)
        rng = episode_rng(cfg.seed, self.index)
        self._scene_rng, _, self._noise_rng = rng.spawn(3)  # the middle stream is the policy's (the agent's)
        self.camera = cam_mod.make_camera(cfg.camera_width, cfg.camera_height)
        self.bounds = cell_mod.bin_bounds()
        self.pixel_size = cell_mod.pixel_size(cfg.resolution)
        self._cell = cell_mod.make_cell()
        try:
            self.robot = load_panda(self._cell.client, self._cell.bin_id) if cfg.robot == "panda" else None
            self._specs = cell_mod.sample_scene(cfg.scene_set, cell_mod.parse_object_count(cfg.objects),
                                                self._scene_rng)
        except BaseException:
            self._cell.close()
            raise
        self.last = None  # the latest sslbench.sim.suction.Pick

    @staticmethod
    def cell_info(cfg):
        """The :class:`sslbench.online.agent.CellInfo` of the simulated cell with settings ``cfg`` (what
        :func:`sslbench.sim.collect.run_episode` gives its GraspLogger)."""
        from sslbench.online.agent import CellInfo
        from sslbench.sim import camera as cam_mod
        from sslbench.sim import cell as cell_mod

        return CellInfo(name=cfg.cell_name, camera=cam_mod.make_camera(cfg.camera_width, cfg.camera_height).to_dict(),
                        bounds=cell_mod.bin_bounds().tolist(), pixel_size=cell_mod.pixel_size(cfg.resolution),
                        source={"kind": "simulation", "generator": {"name": "sslbench.sim", **cfg.data_settings()}},
                        object_set=[s.name for s in cell_mod.OBJECT_SETS[cfg.scene_set]],
                        noise=cfg.noise_model.model_dump() if cfg.noise else None)

    @property
    def episode_id(self) -> str:
        from sslbench.sim.collect import episode_id

        return episode_id(self.cfg.seed, self.index)

    @property
    def scene_seed(self) -> int:
        return int(np.random.SeedSequence([int(self.cfg.seed) & 0xFFFFFFFF, self.index]).generate_state(1)[0])

    @property
    def objects(self) -> int:
        """How many objects the bin is filled with."""
        return len(self._specs)

    def capture(self) -> tuple[np.ndarray, np.ndarray]:
        """The camera frame of the bin as it is: (color uint8 (h,w,3), depth float32 metres (h,w))."""
        from sslbench.sim import camera as cam_mod

        color, depth = cam_mod.render(self._cell.client, self.camera)
        if self.cfg.noise:
            depth = cam_mod.add_depth_noise(depth, self.cfg.noise_model, self._noise_rng)
        return color, depth

    def fill(self) -> None:
        """Drop the bin's objects in and let them settle."""
        from sslbench.sim import cell as cell_mod

        cell_mod.drop_objects(self._cell, self._specs, self._scene_rng)

    def execute(self, grasp) -> bool:
        """Approach, seal, lift and hold at ``grasp.point`` with ``grasp.orientation``; whether it held."""
        from sslbench.sim.suction import attempt

        self.last = attempt(self._cell, np.asarray(grasp.point, dtype=np.float64),
                            np.asarray(grasp.orientation, dtype=np.float64), self.cfg.suction, self.robot)
        return bool(self.last.success)

    def extras(self) -> dict:
        """What the latest attempt did, for its log record."""
        p = self.last
        return {"object": p.object_name, "reason": p.reason, "objects_left": len(self._cell.objects),
                "contact": [round(float(v), 6) for v in p.contact]}

    def is_clear(self) -> bool:
        return not self._cell.objects

    def restore(self, attempts) -> None:
        """Replay ``attempts`` ((grasp, success) pairs, e.g. ``Agent.bin_attempts``) on the freshly filled bin,
        each on a new frame as when it was made: the bin is then as they left it."""
        for grasp, success in attempts:
            self.capture()
            if self.execute(grasp) != bool(success):
                raise RuntimeError(f"bin {self.index}: replaying its attempts did not give their outcomes; "
                                   "the simulation is not the one that made them")

    def close(self) -> None:
        self._cell.close()

    def __enter__(self) -> "SimCell":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
