"""How fast a learner must gain over the warm start to meet issue 16's fixed-figure targets, and how fast ON did.

`online-target-noise.py` plays a policy that is a constant GAIN ahead of the warm start's held-out figure (REF)
from its first attempt on. A learner is not: it starts at the warm start's rate and gains as it learns. This
script plays learning curves instead, with the same bins model (the control runs' objects per bin, a bin ends
when its objects are picked or after max_attempts_per_bin, each bin's rate Beta-spread at the intra-bin
correlation the control's overdispersion gives), and counts how often each curve meets both targets at a seed:
"never below REF after the first 100 attempts" and "the last window >= REF + 10".

Two kinds of curve, each a gain in points over REF as a function of the attempts played before a bin (the rate
is held for the bin's attempts):
- ramps: the gain rises linearly from 0 at the first attempt to G at attempt T, then stays at G (T 0: a
  constant G, the other script's policy);
- the runs' own: for every variant of RUNS_DIR, the ramp that fits its gain over the control, pooled over the
  seeds: each bin's success rate minus the control's in the bin of the same index (the same objects), against
  the run's attempts before the bin, by attempts-weighted least squares. Beside it, the runs' own mean trailing
  window over the control's at the same attempts, to check the fit against.

- the paper's: ramps to the gain of its Table II (ON +18.5, FlexMatch + soft + contextual +26 over its 64% warm
  start) whose trailing window reads +16 where its Fig. 3 reads 80% (ON after ~600 "online sample steps",
  SSL-ConvSAC after ~400), a step read as a grasp attempt and as a training step (10 per attempt).

Beside each curve, its mean trailing window at attempts 200, 400 and 600 and at the end.

    python docs/studies/online-learning-curves.py [RUNS_DIR [REPLICATES]]      (defaults runs/online, 20000)
"""
import importlib.util
import re
import sys
from pathlib import Path
from typing import Callable

import numpy as np


def _sibling(name: str):
    """A script of this folder as a module (its name has dashes, so no import statement reaches it)."""
    spec = importlib.util.spec_from_file_location(name.replace("-", "_"), Path(__file__).with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


noise = _sibling("online-target-noise")
never = _sibling("online-never-below")

GAINS = (10.0, 15.0, 20.0, 25.0)
RAMPS = (0, 150, 300, 600)  # attempts to reach the gain
MARKS = (200, 400, 600)  # attempts at which the mean trailing window is printed

Curve = Callable[[np.ndarray], np.ndarray]  # attempts played before a bin -> gain in points

# The paper's online runs (Fig. 3 left and Table II): from the warm start's 64%, the trailing window reaches 80%
# (+16) after ~600 "online sample steps" for ON and ~400 for SSL-ConvSAC (FlexMatch + soft + contextual), and ends
# at 82.5% (+18.5) and 90% (+26). Its caption adds "a ratio of 10:1 steps per grasp attempt", so a step may be an
# attempt or a training step (600 steps: 60 attempts); both readings are played.
PAPER = (("ON", 18.5, 600), ("FlexMatch + S + C", 26.0, 400))
PAPER_LEVEL = 16.0
STEPS_PER_ATTEMPT = 10


def ramp(gain: float, attempts: int) -> Curve:
    return lambda t: gain * np.minimum(1.0, t / attempts) if attempts else np.full(np.shape(t), gain)


def ramp_through(gain: float, mark: int, level: float, span: float) -> int:
    """The attempts T of the ramp to `gain` whose trailing window over the latest `span` attempts reads `level`
    at attempt `mark` (the window's mean gain, computed on a 1-attempt grid; 0: a constant gain reads it)."""
    t = np.arange(max(0, mark - round(span)), mark)
    reads = [ramp(gain, reach)(t).mean() for reach in range(0, 10 * mark + 1)]
    return int(np.argmin(np.abs(np.array(reads) - level)))


def simulate_curve(objects: np.ndarray, max_attempts: int, ref: float, curve: Curve, rho: float,
                   replicates: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Attempts and successes per bin, each (replicates, bins), of a policy whose rate in a bin is ref (a fraction)
    + curve(attempts before the bin) points, its bins Beta-spread with correlation rho, attempting until a bin's
    objects are picked or after max_attempts."""
    played = np.zeros(replicates)
    attempts, successes = np.empty((replicates, len(objects)), int), np.empty((replicates, len(objects)), int)
    for b, n in enumerate(objects):
        rate = np.clip(ref + curve(played) / 100, 0.005, 0.995)
        if rho > 0:
            strength = (1 - rho) / rho
            rate = rng.beta(rate * strength, (1 - rate) * strength)
        picked = np.cumsum(rng.random((replicates, max_attempts)) < rate[:, None], axis=1)
        cleared = picked >= n
        attempts[:, b] = np.where(cleared.any(axis=1), cleared.argmax(axis=1) + 1, max_attempts)
        successes[:, b] = np.minimum(picked[:, -1], n)
        played += attempts[:, b]
    return attempts, successes


def play(control, curve: Curve, rho: float, replicates: int, rng: np.random.Generator) -> dict:
    """Per replicate: whether each target holds, and the trailing window at MARKS and at the end (%)."""
    attempts, successes = simulate_curve(control.objects, control.max_attempts, control.ref, curve, rho,
                                         replicates, rng)
    rates, after = noise.trailing(attempts, successes, control.window)
    s = noise.summaries(rates, after, 100 * control.ref)
    played = np.cumsum(attempts, axis=1)
    marks = {m: rates[np.arange(replicates), np.minimum((played < m).sum(axis=1), rates.shape[1] - 1)]
             for m in MARKS}
    return {"never": s["below"] == 0, "last": s["last"] >= 100 * control.ref + 10, "marks": marks,
            "end": s["last"]}


def fitted_ramp(t: np.ndarray, gain: np.ndarray, weight: np.ndarray, longest: int) -> tuple[float, int, float]:
    """(G, T, SE of G): the ramp G * min(1, t / T) that fits per-bin gains by attempts-weighted least squares,
    T searched over 10 to `longest` attempts in steps of 10 (G has a closed form at each T)."""
    best = None
    for reach in range(10, max(10, longest) + 1, 10):
        x = np.minimum(1.0, t / reach)
        g = (weight * x * gain).sum() / (weight * x * x).sum()
        sse = (weight * (gain - g * x) ** 2).sum()
        if best is None or sse < best[0]:
            best = (sse, g, reach, x)
    sse, g, reach, x = best
    sigma2 = sse / (len(t) - 2) / weight.mean()  # per-attempt-weight residual variance
    return float(g), reach, float(np.sqrt(sigma2 / ((weight / weight.mean()) * x * x).sum()))


def fitted_slope(t: np.ndarray, gain: np.ndarray, weight: np.ndarray) -> tuple[float, float]:
    """(slope, its SE) in points per 100 attempts of the straight line through 0 that fits per-bin gains by
    attempts-weighted least squares (G and T of a ramp that ends near the run's end are confounded; its slope
    is not)."""
    x = t / 100
    slope = (weight * x * gain).sum() / (weight * x * x).sum()
    sigma2 = (weight * (gain - slope * x) ** 2).sum() / (len(t) - 1) / weight.mean()
    return float(slope), float(np.sqrt(sigma2 / ((weight / weight.mean()) * x * x).sum()))


def window_at(metrics: list, mark: int) -> float:
    """The run's trailing window (%) over the latest WINDOW bins, ending with the bin that holds attempt `mark`
    (the last bin if the run is shorter)."""
    n = next((i for i, b in enumerate(metrics, start=1) if b["step"] >= mark), len(metrics))
    bins = metrics[max(0, n - never.WINDOW):n]
    return 100 * sum(b["bin_successes"] for b in bins) / sum(b["bin_attempts"] for b in bins)


def fitted_gains(runs: dict, controls: dict) -> dict[str, dict]:
    """Variant -> its ramp fitted to the per-bin differences from the control (the bin of the same index, the
    same objects) of its runs at every seed that has a control, pooled over the seeds: G, T, the SE of G, the
    runs pooled, and the runs' own mean trailing window over the control's at MARKS and at the end."""
    points: dict[str, list[tuple[float, float, float]]] = {}
    observed: dict[str, list[list[float]]] = {}
    longest: dict[str, int] = {}
    for name, (metrics, _) in runs.items():
        if "control" in name or never.seed(name) not in controls:
            continue
        variant = re.sub(r"-seed\d+$", "", name)
        base = controls[never.seed(name)][0]
        before = 0
        for mine, theirs in zip(metrics, base):
            gain = 100 * (mine["bin_successes"] / mine["bin_attempts"]
                          - theirs["bin_successes"] / theirs["bin_attempts"])
            points.setdefault(variant, []).append((before, gain, mine["bin_attempts"]))
            before += mine["bin_attempts"]
        longest[variant] = max(longest.get(variant, 0), before)
        last = window_at(metrics, before) - window_at(base, sum(b["bin_attempts"] for b in base))
        observed.setdefault(variant, []).append([window_at(metrics, m) - window_at(base, m) for m in MARKS] + [last])
    fits = {}
    for variant, pts in points.items():
        if len(pts) < 3:  # a ramp has two parameters
            continue
        t, g, w = (np.array(x, float) for x in zip(*pts))
        gain, reach, se = fitted_ramp(t, g, w, longest[variant])
        slope, slope_se = fitted_slope(t, g, w)
        fits[variant] = {"gain": gain, "reach": reach, "se": se, "slope": slope, "slope_se": slope_se,
                         "runs": len(observed[variant]),
                         "observed": np.mean(observed[variant], axis=0)}
    return fits


def main(runs_dir: str = "runs/online", replicates: int = 20000, seed: int = 0) -> None:
    try:
        controls = noise.load_controls(runs_dir)
    except SystemExit as e:  # its one line, under this script's name
        sys.exit(str(e).replace("online-target-noise:", "online-learning-curves:", 1))
    runs = never.load(runs_dir)
    control_runs = {never.seed(k): v for k, v in runs.items() if "control" in k}
    missing = sorted(k for k in runs if "control" not in k and never.seed(k) not in control_runs)
    if missing:
        sys.exit(f"online-learning-curves: {runs_dir} has no finished control run for {', '.join(missing)}")
    fits = fitted_gains(runs, control_runs)
    rng = np.random.default_rng(seed)
    curves = [(f"ramp to {g:+.0f} by attempt {t}" if t else f"constant {g:+.0f}", ramp(g, t))
              for g in GAINS for t in RAMPS]
    for variant, f in fits.items():
        seen = " ".join(f"{x:+5.1f}" for x in f["observed"])
        print(f"{variant} ({f['runs']} runs): its fit over the control is a ramp to {f['gain']:+.1f} (SE "
              f"{f['se']:.1f}) by attempt {f['reach']}, a straight line {f['slope']:+.2f} (SE {f['slope_se']:.2f}) "
              f"points per 100 attempts; its own mean window over the control's at "
              f"{', '.join(map(str, MARKS))} and the end: {seen}")
        curves.append((f"{variant}'s fit", ramp(f["gain"], f["reach"])))
    span = np.mean([c.attempts.mean() * c.window for c in controls.values()])
    for name, gain, steps in PAPER:
        for mark, unit in ((steps, "an attempt"), (steps // STEPS_PER_ATTEMPT, "a training step")):
            reach = ramp_through(gain, mark, PAPER_LEVEL, span)
            curves.append((f"paper {name}, a step = {unit}: +{gain:g} by {reach}", ramp(gain, reach)))
    seeds = sorted(controls, key=int)
    rhos = {s: noise.intra_bin_correlation(controls[s].attempts, controls[s].successes) for s in seeds}
    print(f"bins model, {replicates} runs per curve and seed; REF " + ", ".join(
        f"seed {s} {100 * controls[s].ref:.1f}% (RHO {rhos[s]:.3f})" for s in seeds))
    head = " | ".join(f"seed {s}: never, last>=+10, both" for s in seeds)
    marks = " ".join(f"{'@' + str(m):>5s}" for m in MARKS)
    print(f"{'curve':60s} | {head} | all seeds | mean window {marks}   end (gain over REF)")
    for label, curve in curves:
        cells, joint, windows = [], 1.0, {m: [] for m in MARKS + ("end",)}
        for s in seeds:
            r = play(controls[s], curve, rhos[s], replicates, rng)
            both = (r["never"] & r["last"]).mean()
            joint *= both
            cells.append(f"{r['never'].mean():13.2f} {r['last'].mean():11.2f} {both:5.2f}")
            for m in MARKS:
                windows[m].append(r["marks"][m].mean() - 100 * controls[s].ref)
            windows["end"].append(r["end"].mean() - 100 * controls[s].ref)
        means = " ".join(f"{np.mean(windows[m]):+5.1f}" for m in MARKS)
        print(f"{label:60s} | {' | '.join(cells)} | {joint:9.3f} | {'':11s} {means} {np.mean(windows['end']):+5.1f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) > 1 and not re.fullmatch(r"[1-9][0-9]*", args[1]):
        sys.exit(f"online-learning-curves: REPLICATES must be a whole number above 0, not {args[1]!r}")
    main(args[0] if args else "runs/online", int(args[1]) if len(args) > 1 else 20000)
