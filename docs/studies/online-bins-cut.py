"""What recipes/online.yaml would report at N bins instead of its 80, read off a finished run of it.

The first N bins of an online run do not depend on how many bins follow (no schedule reads the total), so an
80-bin run's metrics.jsonl holds the windows of every shorter run on the same seeds. For N = 40, 45, ..., 80:
the estimated budget (SELECTION_MIN, the warm start's making and selection from nothing: 18 min on the machines of
2026-12-23/24, 10 min on the faster one of 2026-12-24 evening; pass the machine's own as the second argument, plus
half the runs' compute to bin N: the loop's wall time there and each run's own overhead, held-out evaluation
and ingest, from run.json), ON's last 15-bin window and the control's on the same bins, ON's lowest trailing
window after the first 100 attempts, its BCR, and the SSL variants' gain over the control.

    python docs/studies/online-bins-cut.py [RUNS_DIR [SELECTION_MIN]]      (defaults runs/online, 18)
"""
import glob
import json
import re
import sys

SELECTION_MIN = 18.0
WINDOW = 15


def load(runs_dir: str) -> dict:
    """NAME-seedN -> (metrics, overhead s) of every finished run (an ok result.json, metrics and compute time)."""
    runs = {}
    for d in sorted(glob.glob(f"{runs_dir}/online-*-seed*")):
        name = d.rsplit("/", 1)[-1].rsplit("-", 1)[0].removeprefix("online-")
        try:
            ok = json.load(open(f"{d}/result.json")).get("status") == "ok"
            metrics = [json.loads(line) for line in open(f"{d}/metrics.jsonl")]
            compute = json.load(open(f"{d}/run.json"))["compute_time_s"]
        except (OSError, ValueError, KeyError):  # unfinished or unreadable
            continue
        if ok and metrics and compute is not None and re.search(r"seed\d+$", name):
            runs[name] = (metrics, compute - metrics[-1]["wall_time_s"])
    return runs


def seed(name: str) -> str:
    return re.search(r"seed(\d+)$", name).group(1)


def window(metrics: list, n: int) -> tuple[float, float]:
    """SR and BCR (%) over bins n-15 .. n-1."""
    bins = metrics[n - WINDOW:n]
    sr = 100 * sum(b["bin_successes"] for b in bins) / sum(b["bin_attempts"] for b in bins)
    return sr, 100 * sum(b["bin_cleared"] for b in bins) / WINDOW


def lowest(metrics: list, n: int) -> float:
    return min(100 * b["trailing_success_rate"] for b in metrics[:n] if b["step"] > 100)


def main(runs_dir: str, selection_min: float = SELECTION_MIN) -> None:
    runs = load(runs_dir)
    seeds = sorted({seed(k) for k in runs if k.startswith("on-seed")}, key=int)
    missing = sorted({f"{kind}-seed{seed(k)}" for k in runs for kind in ("control-on", "on")} - set(runs))
    if not seeds or missing:
        sys.exit(f"online-bins-cut: {runs_dir} has no finished " + (", ".join(missing) if seeds else "on-seedN")
                 + " run (recipes/online.yaml's control and on blocks)")
    print("bins  budget | " + " | ".join(f"ON seed {s}: SR  control  gain  lowest  BCR" for s in seeds)
          + " | SSL gain: mean (lowest)")
    for n in range(40, len(runs[f"on-seed{seeds[0]}"][0]) + 1, 5):
        budget = selection_min + sum(m[n - 1]["wall_time_s"] + over for m, over in runs.values()) / 2 / 60
        row = f"{n:4d} {budget:5.1f} min |"
        for s in seeds:
            on, control = runs[f"on-seed{s}"][0], runs[f"control-on-seed{s}"][0]
            (sr, bcr), (c, _) = window(on, n), window(control, n)
            row += f" {sr:13.1f} {c:8.1f} {sr - c:+5.1f} {lowest(on, n):7.1f} {bcr:4.1f} |"
        gains = [window(m, n)[0] - window(runs[f"control-on-seed{seed(k)}"][0], n)[0]
                 for k, (m, _) in runs.items() if not k.startswith(("on-", "control-"))]
        row += f" {sum(gains) / len(gains):+5.1f} ({min(gains):+5.1f})" if gains else ""
        print(row)


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) > 1 and not re.fullmatch(r"\d+(\.\d*)?|\.\d+", args[1]):
        sys.exit(f"online-bins-cut: SELECTION_MIN must be a number of minutes, not {args[1]!r}")
    main(args[0] if args else "runs/online", float(args[1]) if len(args) > 1 else SELECTION_MIN)
