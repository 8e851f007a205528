"""How far ahead of the warm start a policy must be to meet issue 16's fixed-figure targets by chance alone.

Issue 16 reads ON's trailing windows (the latest 15 bins, ~217 attempts) against one number, the warm start's
greedy success on the held-out bins (REF, the control's result.json sim_success_rate, 60.7% in the committed
report): "never below REF after the first 100 attempts" and "the last window >= REF + 10". A window is a
sample, so both targets are also a matter of luck. This script asks how much: it plays, many times over, a
policy that succeeds at a constant REF + GAIN from its first attempt on, on bins holding the control runs'
objects, and counts how often it meets each target at one seed.

A simulated bin is played as the online loop plays one: attempts until its objects are all picked or after the
run's max_attempts_per_bin (15), so a better policy clears more bins in fewer attempts. (In the committed runs
19 of the 192 cleared bins had lost one object otherwise; that is left out.) Two models of an attempt:
- binomial: every attempt succeeds with the same probability;
- bins: each bin has its own rate, Beta-distributed around the policy's with the intra-bin correlation RHO
  that the control's overdispersion gives (phi = 1 + (mean attempts per bin - 1) * RHO, phi the Pearson
  dispersion of its per-bin successes), the same RHO at every rate.
The check of the fit, at GAIN 0 beside the control (the warm start acting alone on the recipe's bins): the
windows below REF, the lowest window and the windows' spread (SD).

A learner starts at the warm start's rate and gains as it learns, so under these models the gains printed are
lower bounds on what ON would need (online-learning-curves.py plays learners). A recipe meets a target when it
meets it at every seed (at two seeds, about the product of the two seeds' chances). Last, the chance that a
policy at 60% to 65% reads under 60% on 600 or 1,000 held-out attempts (issue 16's "the warm start >= 60%").

    python docs/studies/online-target-noise.py [RUNS_DIR [REPLICATES]]      (defaults runs/online, 20000)
"""
import glob
import json
import re
import sys
from dataclasses import dataclass

import numpy as np
from scipy.stats import binom

AFTER = 100
GAINS = (0.0, 2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0)
CHUNK = 2000  # replicates simulated at once (memory: CHUNK x bins x max attempts)


@dataclass
class Control:
    attempts: np.ndarray  # per bin
    successes: np.ndarray
    objects: np.ndarray
    ref: float  # the greedy held-out figure, a fraction
    window: int
    max_attempts: int


def load_controls(runs_dir: str) -> dict[str, Control]:
    """seed -> the finished control run of that seed (an ok result.json; a failed or unfinished run is left out)."""
    controls = {}
    for d in sorted(glob.glob(f"{runs_dir}/online-control-*")):
        seed = re.search(r"seed(\d+)-[0-9a-f]+$", d)
        try:
            result = json.load(open(f"{d}/result.json"))
            metrics = [json.loads(line) for line in open(f"{d}/metrics.jsonl")]
            config = json.load(open(f"{d}/config.json"))
        except (OSError, ValueError):
            continue
        if seed is None or result.get("status") != "ok":
            continue
        if result.get("sim_success_rate") is None:
            sys.exit(f"online-target-noise: {d}/result.json has no sim_success_rate (the recipe's evaluation.sim)")
        controls[seed.group(1)] = Control(*(np.array([b[k] for b in metrics]) for k in
                                            ("bin_attempts", "bin_successes", "bin_objects")),
                                          float(result["sim_success_rate"]), config["window"],
                                          config["max_attempts_per_bin"])
    if not controls:
        sys.exit(f"online-target-noise: {runs_dir} holds no finished control run (online-control-...-seedN-ID "
                 "with an ok result.json); run recipes/online.yaml's control block first")
    return controls


def intra_bin_correlation(attempts: np.ndarray, successes: np.ndarray) -> float:
    """RHO from the Pearson dispersion of per-bin successes around the run's overall rate, within [0, 0.99]."""
    p = successes.sum() / attempts.sum()
    phi = ((successes - attempts * p) ** 2 / (attempts * p * (1 - p))).sum() / (len(attempts) - 1)
    return float(np.clip((phi - 1) / (attempts.mean() - 1), 0.0, 0.99))


def trailing(attempts: np.ndarray, successes: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Every bin's trailing-window rate (%) over the latest `window` bins, and whether that window ends after
    the first AFTER attempts; both (..., bins) for attempts and successes of shape (..., bins)."""
    pad = [(0, 0)] * (attempts.ndim - 1) + [(1, 0)]
    cum_a, cum_s = np.pad(np.cumsum(attempts, axis=-1), pad), np.pad(np.cumsum(successes, axis=-1), pad)
    ends = np.arange(1, attempts.shape[-1] + 1)
    starts = np.maximum(0, ends - window)
    rates = 100 * (cum_s[..., ends] - cum_s[..., starts]) / (cum_a[..., ends] - cum_a[..., starts])
    return rates, cum_a[..., ends] > AFTER


def simulate(objects: np.ndarray, max_attempts: int, rate: float, rho: float, replicates: int,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Attempts and successes per bin, each (replicates, bins), of a policy at `rate` (its bins Beta-spread with
    correlation rho) that attempts until a bin's objects are picked or after max_attempts."""
    shape = (replicates, len(objects))
    if rho > 0:
        strength = (1 - rho) / rho
        rate = rng.beta(rate * strength, (1 - rate) * strength, size=shape)[..., None]
    picked = np.cumsum(rng.random(shape + (max_attempts,)) < rate, axis=-1)
    cleared = picked >= objects[:, None]
    attempts = np.where(cleared.any(axis=-1), cleared.argmax(axis=-1) + 1, max_attempts)
    return attempts, np.minimum(picked[..., -1], objects)


def summaries(rates: np.ndarray, after: np.ndarray, ref: float) -> dict[str, np.ndarray]:
    """Per replicate (or for one run): the windows after the first AFTER attempts below ref, the lowest and
    their SD, and the last window."""
    counted = np.where(after, rates, np.nan)
    return {"below": (after & (rates < ref)).sum(axis=-1), "lowest": np.nanmin(counted, axis=-1),
            "sd": np.nanstd(counted, axis=-1), "last": rates[..., -1]}


def play(control: Control, rate: float, rho: float, replicates: int, rng: np.random.Generator) -> dict:
    parts = [summaries(*trailing(*simulate(control.objects, control.max_attempts, rate, rho, n, rng),
                                 control.window), 100 * control.ref)
             for n in [CHUNK] * (replicates // CHUNK) + [replicates % CHUNK] if n]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def spread(x: np.ndarray) -> str:
    lo, mid, hi = np.percentile(x, [5, 50, 95])
    return f"{mid:.1f} [{lo:.1f}, {hi:.1f}]"


def main(runs_dir: str = "runs/online", replicates: int = 20000, seed: int = 0) -> None:
    controls = load_controls(runs_dir)
    rng = np.random.default_rng(seed)
    for s, control in controls.items():
        ref, rho = 100 * control.ref, intra_bin_correlation(control.attempts, control.successes)
        own = summaries(*trailing(control.attempts, control.successes, control.window), ref)
        print(f"seed {s}: {len(control.attempts)} bins, {control.attempts.sum()} attempts, "
              f"{control.window}-bin windows (~{control.attempts.mean() * control.window:.0f} attempts); REF "
              f"{ref:.1f}%; the control {100 * control.successes.sum() / control.attempts.sum():.1f}% over the "
              f"run; RHO {rho:.3f}")
        print("  fit at gain 0, median [5%, 95%] | windows below REF | lowest window | windows' SD")
        print(f"  the control {'':18s} | {own['below']:17d} | {own['lowest']:13.1f} | {own['sd']:11.2f}")
        fits = {}
        for name, r in (("binomial", 0.0), ("bins", rho)):
            fits[name] = play(control, control.ref, r, replicates, rng)
            f = fits[name]
            print(f"  {name:8s} model {'':15s} | {spread(f['below']):>17s} | {spread(f['lowest']):>13s} | "
                  f"{spread(f['sd']):>11s}   P(SD >= the control's) {(f['sd'] >= own['sd']).mean():.2f}")
        print(f"{'gain':>5s} {'rate':>5s} | {'binomial: below REF':>19s} {'P(never)':>8s} {'P(last>=+10)':>12s} | "
              f"{'bins: below REF':>15s} {'P(never)':>8s} {'P(last>=+10)':>12s}")
        for gain in GAINS:
            rate = min(ref + gain, 99.0) / 100
            row = f"{gain:+5.1f} {100 * rate:5.1f} |"
            for name, r, width in (("binomial", 0.0, 19), ("bins", rho, 15)):
                f = fits[name] if gain == 0 else play(control, rate, r, replicates, rng)
                lo, hi = np.percentile(f["below"], [5, 95])
                below = f"{f['below'].mean():.1f} [{lo:.0f}, {hi:.0f}]"
                row += f" {below:>{width}s} {(f['below'] == 0).mean():8.3f} {(f['last'] >= ref + 10).mean():12.3f} |"
            print(row.rstrip(" |"))
        print()
    ref = 100 * next(iter(controls.values())).ref
    for n in (600, 1000):
        chances = ", ".join(f"{rate:.1f}%: {binom.cdf(np.ceil(0.6 * n) - 1, n, rate / 100):.2f}"
                            for rate in (60.0, ref, 62.0, 65.0))
        print(f"under 60% on {n} held-out attempts, the chance of a policy at {chances}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) > 1 and not re.fullmatch(r"[1-9][0-9]*", args[1]):
        sys.exit(f"online-target-noise: REPLICATES must be a whole number above 0, not {args[1]!r}")
    main(args[0] if args else "runs/online", int(args[1]) if len(args) > 1 else 20000)
