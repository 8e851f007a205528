"""The in-memory replay buffer of an online run: a FIFO ring of the latest ``capacity`` attempts.

Each attempt is stored as the network's state tensor (7, H, W), its heightmap pixel (row, col), the
executed Euler action (3,) and the reward 0/1, in slot ``attempt number % capacity``. The slot is the
sample's ``index`` in a :class:`sslbench.train.step.Batch`, i.e. its row in the PseudoLabeler's
per-sample curriculum state (``num_samples = capacity``); a new attempt that overwrites a slot takes
over that row, and the agent empties the row first (:meth:`sslbench.ssl.PseudoLabeler.forget`), so none
of the old attempt's FlexMatch classes survive where the new one is not confident.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sslbench.train.step import Batch


class ReplayBuffer:
    def __init__(self, capacity: int, image_shape: tuple[int, int], device: torch.device | str = "cpu"):
        h, w = int(image_shape[0]), int(image_shape[1])
        self.capacity = int(capacity)
        self.device = torch.device(device)
        self.states = torch.zeros((self.capacity, 7, h, w), dtype=torch.float32, device=self.device)
        self.pixels = torch.zeros((self.capacity, 2), dtype=torch.long, device=self.device)
        self.actions = torch.zeros((self.capacity, 3), dtype=torch.float32, device=self.device)
        self.rewards = torch.zeros((self.capacity,), dtype=torch.float32, device=self.device)
        self.added = 0  # attempts ever added

    def __len__(self) -> int:
        return min(self.added, self.capacity)

    def add(self, state: Tensor, pixel: tuple[int, int], action, reward: float) -> int:
        """Store one attempt (state (7, H, W) or (1, 7, H, W)); returns its slot."""
        slot = self.added % self.capacity
        self.states[slot] = state.reshape(self.states.shape[1:]).to(self.device)
        self.pixels[slot] = torch.as_tensor([int(pixel[0]), int(pixel[1])], dtype=torch.long)
        self.actions[slot] = torch.as_tensor(action, dtype=torch.float32).reshape(3)
        self.rewards[slot] = float(reward)
        self.added += 1
        return slot

    def sample(self, batch_size: int, gen: torch.Generator) -> Batch:
        """``batch_size`` attempts drawn uniformly with replacement (``gen``: a CPU generator)."""
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = torch.randint(0, len(self), (batch_size,), generator=gen).to(self.device)
        return Batch(self.states[idx], self.pixels[idx], self.actions[idx], self.rewards[idx], idx)

    def state_dict(self) -> dict:
        n = len(self)
        return {"capacity": self.capacity, "added": self.added, "states": self.states[:n].cpu().clone(),
                "pixels": self.pixels[:n].cpu().clone(), "actions": self.actions[:n].cpu().clone(),
                "rewards": self.rewards[:n].cpu().clone()}

    def load_state_dict(self, sd: dict) -> None:
        if int(sd["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {sd['capacity']} in the checkpoint, {self.capacity} configured")
        n = int(sd["states"].shape[0])
        if tuple(sd["states"].shape[1:]) != tuple(self.states.shape[1:]):
            raise ValueError(f"replay states of shape {tuple(sd['states'].shape[1:])} in the checkpoint, "
                             f"{tuple(self.states.shape[1:])} configured")
        self.added = int(sd["added"])
        self.states[:n] = sd["states"].to(self.device)
        self.pixels[:n] = sd["pixels"].to(self.device)
        self.actions[:n] = sd["actions"].to(self.device)
        self.rewards[:n] = sd["rewards"].to(self.device)
