"""Issue 16's "never below the warm start after the first 100 attempts", read three ways off finished online runs.

Every run of a runs folder is paired with the control of its seed (the run whose name has "control": the warm
start acting on the same bins without training). For each trailing window (the latest 15 bins, fewer before bin
15) that ends after attempt 100, it counts the windows below REF (default: the control's own greedy figure on the
held-out bins, result.json's sim_success_rate, i.e. the warm start's), the windows below the control's window on
the same bins, and the largest deficit against the control, with a one-sided Fisher exact p for that window (the
run's successes of its attempts against the control's). The control's own count below REF says how much of the
first reading is the bins rather than learning.

    python docs/studies/online-never-below.py [RUNS_DIR [REF_PERCENT]]     (default runs/online)
"""
import glob
import json
import re
import sys

from scipy.stats import fisher_exact

WINDOW = 15
AFTER = 100


def load(runs_dir: str) -> dict:
    """NAME-seedN -> (metrics, result) of every finished run (an ok result.json and its metrics.jsonl)."""
    runs = {}
    for d in sorted(glob.glob(f"{runs_dir}/online-*-seed*")):
        name = d.rsplit("/", 1)[-1].removeprefix("online-").rsplit("-", 1)[0]
        try:
            result = json.load(open(f"{d}/result.json"))
            metrics = [json.loads(line) for line in open(f"{d}/metrics.jsonl")]
        except (OSError, ValueError):  # unfinished or unreadable
            continue
        if result.get("status") == "ok" and metrics and re.search(r"seed\d+$", name):
            runs[name] = (metrics, result)
    return runs


def seed(name: str) -> str:
    return re.search(r"seed(\d+)$", name).group(1)


def windows(metrics: list) -> list[tuple[int, int, int]]:
    """(bin, successes, attempts) of each trailing window that ends after the first AFTER attempts."""
    out = []
    for n, b in enumerate(metrics, start=1):
        if b["step"] > AFTER:
            bins = metrics[max(0, n - WINDOW):n]
            out.append((b["bin"], sum(x["bin_successes"] for x in bins), sum(x["bin_attempts"] for x in bins)))
    return out


def main(runs_dir: str = "runs/online", ref: float | None = None) -> None:
    runs = load(runs_dir)
    controls = {seed(k): v for k, v in runs.items() if "control" in k}
    missing = sorted({k for k in runs if "control" not in k and seed(k) not in controls})
    if not runs or missing:
        sys.exit(f"online-never-below: {runs_dir} " + (f"has no finished control run for {', '.join(missing)}"
                 if missing else "holds no finished online run (online-NAME-ID with a result.json)"))
    print(f"{'run':44s} windows  below REF  lowest (bin) | control below REF | below control  "
          "largest deficit (bin, Fisher p)")
    for name, (metrics, _) in runs.items():
        if "control" in name:
            continue
        control, cresult = controls[seed(name)]
        level = ref if ref is not None else 100 * cresult["sim_success_rate"]
        own, base = windows(metrics), windows(control)
        rates = [100 * s / a for _, s, a in own]
        crates = [100 * s / a for _, s, a in base]
        low = min(range(len(rates)), key=rates.__getitem__)
        gaps = [r - c for r, c in zip(rates, crates)]
        worst = min(range(len(gaps)), key=gaps.__getitem__)
        (_, s, a), (_, cs, ca) = own[worst], base[worst]
        p = fisher_exact([[s, a - s], [cs, ca - cs]], alternative="less")[1]
        print(f"{name:44s} {len(own):7d}  {sum(r < level for r in rates):3d} <{level:4.1f}  {rates[low]:5.1f} "
              f"({own[low][0]:2d}) | {sum(c < level for c in crates):17d} | {sum(g < 0 for g in gaps):13d}  "
              f"{gaps[worst]:+5.1f} ({own[worst][0]:2d}, p = {p:.2f})")


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) > 1 and not re.fullmatch(r"\d+(\.\d*)?|\.\d+", args[1]):
        sys.exit(f"online-never-below: REF_PERCENT must be a number, not {args[1]!r}")
    main(args[0] if args else "runs/online", float(args[1]) if len(args) > 1 else None)
