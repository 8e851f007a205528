"""The metrics a run records, what is better for each, and how to read one from a run.

A metric is a key of ``result.json`` (its final value) and, when it is measured every epoch, of each
``metrics.jsonl`` line. ``direction`` says what is better ("lower" for errors, "higher" for success rates,
None for counts and timings: no best and no better/worse marks). ``log``: the metric is compared on the log
scale (a positive error whose spread grows with its size; a paired difference is then a ratio).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sslbench.errors import UserError
from sslbench.report.runs import Run


@dataclass(frozen=True)
class Metric:
    name: str
    label: str
    direction: str | None  # "lower" | "higher" | None
    factor: float = 1.0  # display value = raw value x factor
    unit: str = ""  # of the display value
    log: bool = False
    per_epoch: str | None = None  # the metrics.jsonl key, when measured every epoch
    kind: str = "offline"  # "offline" (Table I) | "online" (Table II)
    clip: tuple[float, float] = (-math.inf, math.inf)  # the display values it can take

    @property
    def better(self) -> str:
        return {"lower": "lower is better", "higher": "higher is better"}.get(self.direction, "no better side")

    def title(self) -> str:
        return f"{self.label} ({self.unit})" if self.unit else self.label

    def sign(self) -> int:
        """+1 when higher is better, -1 when lower is, 0 without a direction."""
        return {"lower": -1, "higher": 1}.get(self.direction, 0)


_MSE = {"direction": "lower", "factor": 1e3, "unit": "x 1e-3", "log": True, "clip": (0.0, math.inf)}
_RATE = {"direction": "higher", "factor": 100.0, "unit": "%", "clip": (0.0, 100.0)}

METRICS: dict[str, Metric] = {m.name: m for m in [
    Metric("eval_mse", "eval MSE", per_epoch="eval_mse", **_MSE),
    Metric("eval_mse_attempts", "eval MSE, attempts only", per_epoch="eval_mse_attempts", **_MSE),
    Metric("eval_mse_negatives", "eval MSE, negatives only", per_epoch="eval_mse_negatives", **_MSE),
    Metric("eval_bce", "eval BCE", direction="lower", log=True, per_epoch="eval_bce", clip=(0.0, math.inf)),
    Metric("val_mse", "validation MSE", per_epoch="val_mse", **_MSE),
    Metric("val_mse_attempts", "validation MSE, attempts only", per_epoch="val_mse_attempts", **_MSE),
    Metric("constant_predictor_mse", "constant predictor MSE (train success rate)", **_MSE),
    Metric("best_constant_mse", "best constant MSE (in hindsight)", **_MSE),
    Metric("constant_mse_attempts", "constant predictor MSE, attempts only", **_MSE),
    Metric("constant_mse_negatives", "constant predictor MSE, negatives only", **_MSE),
    Metric("dense_gt_mse", "dense ground-truth MSE", **_MSE),
    Metric("dense_gt_constant_mse", "dense ground-truth MSE of a constant", **_MSE),
    Metric("sim_success_rate", "closed-loop success in simulation", **_RATE),
    Metric("sim_heuristic_success_rate", "closed-loop success of the heuristic policy", **_RATE),
    Metric("sim_random_success_rate", "closed-loop success of a random policy", **_RATE),
    Metric("sim_attempts", "closed-loop attempts", direction=None),
    Metric("pseudo_label_fraction_last", "pseudo-label fraction, last epoch", direction=None, factor=100.0,
           unit="%", per_epoch="pseudo_label_fraction", clip=(0.0, 100.0)),
    Metric("pseudo_label_fraction_first", "pseudo-label fraction, first epoch", direction=None, factor=100.0,
           unit="%", clip=(0.0, 100.0)),
    Metric("wall_time_s", "training wall time", direction=None, unit="s", clip=(0.0, math.inf)),
    Metric("success_rate", "grasp success rate (SR)", kind="online", **_RATE),
    Metric("bin_completion_rate", "bin completion rate (BCR)", kind="online", **_RATE),
    Metric("success_rate_first_window", "SR over the first window", kind="online", **_RATE),
    Metric("bin_completion_rate_first_window", "BCR over the first window", kind="online", **_RATE),
]}

#: the order of the side-by-side summary (metrics absent from every run are left out)
SUMMARY_ORDER = [
    "eval_mse", "eval_mse_attempts", "eval_mse_negatives", "constant_predictor_mse", "constant_mse_attempts",
    "constant_mse_negatives", "best_constant_mse", "dense_gt_mse", "dense_gt_constant_mse", "val_mse",
    "eval_bce", "sim_success_rate", "sim_heuristic_success_rate", "sim_random_success_rate", "sim_attempts",
]
NOT_METRICS = {"epochs", "train_size", "diverged_epoch", "seed", "window", "train_steps", "format_version"}
#: recorded, selectable with --metric, but bookkeeping rather than a result: not in the side-by-side summary
NOT_SUMMARY = {"pseudo_label_fraction_first", "pseudo_label_fraction_last", "wall_time_s", "compute_time_s",
               "attempts", "successes", "bins", "bins_cleared"}


def _num(x) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def value(run: Run, metric: Metric, epoch: int | None = None) -> float | None:
    """The run's raw value of ``metric``: its result.json value, or its metrics.jsonl value at ``epoch``."""
    if epoch is None:
        return _num(run.result.get(metric.name))
    if metric.per_epoch is None:
        return None
    row = next((m for m in run.metrics if m.get("epoch") == epoch), None)
    return None if row is None else _num(row.get(metric.per_epoch))


def recorded(runs: list[Run]) -> list[str]:
    """The numeric result.json keys any of ``runs`` has a value for, summary order first."""
    found = {k for r in runs for k, v in r.result.items() if _num(v) is not None and k not in NOT_METRICS}
    known = [n for n in [*SUMMARY_ORDER, *METRICS] if n in found]
    return list(dict.fromkeys([*known, *sorted(found - set(known))]))


def resolve(name: str, runs: list[Run], kind: str = "offline") -> Metric:
    """The metric ``name`` for these runs; an unknown name that the runs record gets no direction."""
    have = recorded(runs)
    if name in METRICS and name in have:
        return METRICS[name]
    if name in have:
        return Metric(name, name, None, kind=kind)
    listed = ", ".join(have) or "none"
    raise UserError(f"metric {name!r} is not recorded by the {kind} runs (result.json has: {listed})")


def get(name: str, kind: str = "offline") -> Metric:
    return METRICS.get(name) or Metric(name, name, None, kind=kind)


def val_epoch(run: Run) -> int | None:
    """The epoch with the lowest ``val_mse`` in metrics.jsonl (the earliest on ties); None without one."""
    best = None
    for m in run.metrics:
        v, e = _num(m.get("val_mse")), m.get("epoch")
        if v is not None and isinstance(e, int) and (best is None or v < best[0]):
            best = (v, e)
    return None if best is None else best[1]


def at_val_epoch(metric: Metric):
    """A run -> value reader for the metric at the run's validation-selected epoch."""
    def pick(run: Run) -> float | None:
        e = val_epoch(run)
        return None if e is None else value(run, metric, e)

    return pick
