"""Online-learning metrics (paper, Physical Robot Setup, Metrics).

Grasp success rate (SR): successful grasps over attempts, and bin completion rate (BCR): cleared
bins over bins, both over the latest ``window`` (15) completed bins. An episode (bin) ends when it is
clear or after ``max_attempts`` (15) attempts; a bin counts as complete only when it was cleared.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class BinRecord:
    """One finished bin: how many attempts, how many succeeded, and whether it was cleared."""

    attempts: int
    successes: int
    cleared: bool


@dataclass
class TrailingMetrics:
    """Book-keeping of SR and BCR over the latest ``window`` bins, logged against grasp steps."""

    window: int = 15
    bins: list[BinRecord] = field(default_factory=list)
    steps: int = 0

    def add_bin(self, attempts: int, successes: int, cleared: bool) -> dict:
        if attempts < 0 or successes < 0 or successes > attempts:
            raise ValueError(f"invalid bin: {successes} successes in {attempts} attempts")
        self.bins.append(BinRecord(attempts, successes, cleared))
        self.steps += attempts
        return self.snapshot()

    def latest(self) -> list[BinRecord]:
        return self.bins[-self.window:]

    def success_rate(self) -> float:
        recent = self.latest()
        attempts = sum(b.attempts for b in recent)
        return sum(b.successes for b in recent) / attempts if attempts else 0.0

    def bin_completion_rate(self) -> float:
        recent = self.latest()
        return sum(b.cleared for b in recent) / len(recent) if recent else 0.0

    def snapshot(self) -> dict:
        """One ``metrics.jsonl`` line: the trailing figures after the latest bin."""
        return {
            "step": self.steps,
            "bins_done": len(self.bins),
            "trailing_success_rate": self.success_rate(),
            "trailing_bin_completion_rate": self.bin_completion_rate(),
        }

    def state_dict(self) -> dict:
        return {"window": self.window, "steps": self.steps,
                "bins": [[b.attempts, b.successes, int(b.cleared)] for b in self.bins]}

    @classmethod
    def from_state_dict(cls, state: dict) -> "TrailingMetrics":
        m = cls(window=int(state["window"]), steps=int(state["steps"]))
        m.bins = [BinRecord(int(a), int(s), bool(c)) for a, s, c in state["bins"]]
        return m
