"""How far ahead of the warm start a policy must be to meet issue 16's fixed-figure targets by chance alone.

Issue 16 reads ON's trailing windows (the latest 15 bins, ~215 attempts) against one number, the warm start's
greedy success on the held-out bins (REF, the control's result.json sim_success_rate, 60.7% in the committed
report): "never below REF after the first 100 attempts" and "the last window >= REF + 10". A window is a
sample, so both targets are also a matter of luck. This script asks how much: it plays, many times over, a
policy that succeeds at a constant REF + GAIN on every attempt, with the attempts per bin of the control runs,
and counts how often it meets each target.

Two models of a bin, both fitted to the control runs (the warm start acting alone on the recipe's 80 bins):
- binomial: every attempt succeeds with the same probability;
- bins: each bin has its own rate, Beta-distributed around the policy's with the intra-bin correlation RHO
  that the controls' overdispersion gives (phi = 1 + (mean attempts per bin - 1) * RHO, phi the Pearson
  dispersion of their per-bin successes).
The check of the fit: at GAIN 0 the models' windows below REF should match the controls' own count.

A constant gain from the first attempt on is the kindest case: a learner starts at the warm start's rate and
gains as it learns, so the gains printed are lower bounds on what ON would need; the target holds for a recipe
when it holds at every seed (at two seeds, about the square of one seed's chance). Last, the chance that a
policy at 60% to 65% reads under 60% on 600 or 1,000 held-out attempts (issue 16's "the warm start >= 60%").

    python docs/studies/online-target-noise.py [RUNS_DIR [REPLICATES]]      (defaults runs/online, 20000)
"""
import glob
import json
import re
import sys

import numpy as np
from scipy.stats import binom

WINDOW = 15
AFTER = 100
GAINS = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)


def load_controls(runs_dir: str) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:
    """seed -> (attempts per bin, successes per bin, REF) of each finished control run."""
    controls = {}
    for d in sorted(glob.glob(f"{runs_dir}/online-control-*")):
        if not glob.glob(f"{d}/result.json"):
            continue
        seed = re.search(r"seed(\d+)-[0-9a-f]+$", d)
        if seed is None:
            continue
        metrics = [json.loads(line) for line in open(f"{d}/metrics.jsonl")]
        ref = json.load(open(f"{d}/result.json")).get("sim_success_rate")
        if ref is None:
            sys.exit(f"online-target-noise: {d}/result.json has no sim_success_rate (the recipe's evaluation.sim)")
        controls[seed.group(1)] = (np.array([b["bin_attempts"] for b in metrics]),
                                   np.array([b["bin_successes"] for b in metrics]), float(ref))
    if not controls:
        sys.exit(f"online-target-noise: {runs_dir} holds no finished control run (online-control-...-seedN-ID "
                 "with a result.json); run recipes/online.yaml's control block first")
    return controls


def intra_bin_correlation(attempts: np.ndarray, successes: np.ndarray) -> float:
    """RHO from the Pearson dispersion of per-bin successes around the run's overall rate (0 if underdispersed)."""
    p = successes.sum() / attempts.sum()
    phi = ((successes - attempts * p) ** 2 / (attempts * p * (1 - p))).sum() / (len(attempts) - 1)
    return max(0.0, float((phi - 1) / (attempts.mean() - 1)))


def windows(attempts: np.ndarray, successes: np.ndarray) -> np.ndarray:
    """Trailing-window rates (%) that end after the first AFTER attempts; successes may be (replicates, bins)."""
    ends = np.nonzero(np.cumsum(attempts) > AFTER)[0]
    starts = np.maximum(0, ends - WINDOW + 1)
    cum_a = np.concatenate([[0], np.cumsum(attempts)])
    cum_s = np.concatenate([np.zeros(successes.shape[:-1] + (1,)), np.cumsum(successes, axis=-1)], axis=-1)
    return 100 * (cum_s[..., ends + 1] - cum_s[..., starts]) / (cum_a[ends + 1] - cum_a[starts])


def simulate(attempts: np.ndarray, rate: float, rho: float, replicates: int, rng: np.random.Generator) -> np.ndarray:
    """Successes per bin, (replicates, bins), of a policy at `rate`, its bins Beta-spread with correlation rho."""
    shape = (replicates, len(attempts))
    if rho > 0:
        strength = (1 - rho) / rho
        rate = rng.beta(rate * strength, (1 - rate) * strength, size=shape)
    return rng.binomial(attempts, rate, size=shape)


def main(runs_dir: str = "runs/online", replicates: int = 20000, seed: int = 0) -> None:
    controls = load_controls(runs_dir)
    rng = np.random.default_rng(seed)
    rhos = {s: intra_bin_correlation(a, k) for s, (a, k, _) in controls.items()}
    for s, (attempts, successes, ref) in controls.items():
        ref = 100 * ref
        own = windows(attempts, successes)
        print(f"seed {s}: {len(attempts)} bins, {attempts.sum()} attempts, {len(own)} windows after attempt "
              f"{AFTER} (~{attempts.mean() * WINDOW:.0f} attempts each); REF {ref:.1f}%; the control "
              f"{100 * successes.sum() / attempts.sum():.1f}% over the run, below REF in {int((own < ref).sum())} "
              f"windows; RHO {rhos[s]:.3f}")
        print(f"{'gain':>5s} {'rate':>5s} | {'binomial: below REF':>19s} {'P(never)':>8s} {'P(last>=+10)':>12s} | "
              f"{'bins: below REF':>15s} {'P(never)':>8s} {'P(last>=+10)':>12s}")
        for gain in GAINS:
            rate = min(ref + gain, 99.0) / 100
            row = f"{gain:+5.1f} {100 * rate:5.1f} |"
            for rho, width in ((0.0, 19), (rhos[s], 15)):
                w = windows(attempts, simulate(attempts, rate, rho, replicates, rng))
                below = (w < ref).sum(axis=1)
                lo, hi = np.percentile(below, [5, 95])
                row += (f" {f'{below.mean():.1f} [{lo:.0f}, {hi:.0f}]':>{width}s} {(below == 0).mean():8.3f} "
                        f"{(w[:, -1] >= ref + 10).mean():12.3f} |")
            print(row.rstrip(" |"))
        print()
    ref = 100 * next(iter(controls.values()))[2]
    for n in (600, 1000):
        chances = ", ".join(f"{rate:.1f}%: {binom.cdf(np.ceil(0.6 * n) - 1, n, rate / 100):.2f}"
                            for rate in (60.0, ref, 62.0, 65.0))
        print(f"under 60% on {n} held-out attempts, the chance of a policy at {chances}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) > 1 and not args[1].isdigit():
        sys.exit(f"online-target-noise: REPLICATES must be a whole number, not {args[1]!r}")
    main(args[0] if args else "runs/online", int(args[1]) if len(args) > 1 else 20000)
