"""Output when piped: progress bars on stderr, result lines whole (no wrapping at 80 columns)."""

import io
import subprocess
import sys

from sslbench.progress import progress, results

ENTRY = "from sslbench.cli import main; main()"


def test_results_do_not_wrap_and_progress_draws_on_stderr(capsys, monkeypatch):
    import sslbench.progress as prog

    long = "word " * 60
    results().print(f"[yellow]dropped[/yellow] {long}")
    with progress("{task.description}") as bar:  # stderr is not a terminal here: no bar
        bar.advance(bar.add_task("counting", total=2), 2)
    out = capsys.readouterr()
    assert out.out == f"dropped {long}\n"  # one line, no markup codes
    assert out.err == "" and "counting" not in out.out  # not even a blank line (rich < 15 wrote one)
    monkeypatch.setattr(prog, "_is_tty", lambda stream: stream is sys.stderr)  # a terminal on stderr only
    with progress("{task.description}") as bar:
        bar.advance(bar.add_task("counting", total=2), 2)
    out = capsys.readouterr()
    assert "counting" in out.err and "counting" not in out.out
    monkeypatch.undo()
    with progress(enabled=False) as bar:
        task = bar.add_task("silent", total=3)
        bar.advance(task, 3)
        assert bar.tasks[0].completed == 3
    assert capsys.readouterr().err == ""


def test_ingest_piped_keeps_stdout_for_results(tmp_path):
    """``sslbench ingest ... | cat``: no bar (stderr is not a terminal either), the table and the dropped
    lines unwrapped on stdout."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_ingest import make_log

    log = tmp_path / "a-log-with-a-rather-long-name-so-that-a-wrapped-line-would-show.mcap"
    _, ends, _ = make_log(log, episodes=2, attempts=2)
    log.write_bytes(log.read_bytes()[: (ends[0] + ends[1]) // 2])
    run = subprocess.run([sys.executable, "-c", ENTRY, "ingest", str(log), "--out", str(tmp_path / "d"),
                          "--resolution", "32"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr
    assert "ingest a-log" not in run.stderr and "ingest a-log" not in run.stdout  # no frozen bar in a pipe
    dropped = [line for line in run.stdout.splitlines() if line.startswith("dropped")]
    assert dropped and all(len(line) > 80 and "truncated" in line for line in dropped)
    assert "\x1b[" not in run.stdout  # no terminal codes in a pipe


def test_stream_without_isatty_counts_as_a_pipe():
    from sslbench.progress import _is_tty

    assert not _is_tty(io.StringIO()) and not _is_tty(object())


def test_training_bars_stay_off_a_pipe(tmp_path, capsys):
    """train, a pack and pretrain asked for a bar (``progress=True``) draw it through :func:`progress`: with
    stdout and stderr not terminals nothing of it is written (rich's own console would print the bar's last
    frame on stdout, and before rich 14.3 a disabled bar still wrote a blank line)."""
    from sslbench.dataset import make_split, make_synthetic_dataset
    from sslbench.train.config import TrainConfig
    from sslbench.train.loop import train
    from sslbench.train.packed import train_pack
    from sslbench.train.pretrain import PretrainConfig, pretrain

    data = tmp_path / "ds"
    make_synthetic_dataset(data, episodes=4, attempts_per_episode=4, resolution=16, seed=0, with_gt=True)
    make_split(data, train=8, eval=4, seed=0, negatives_per_image=1)
    net = {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}
    cfg = TrainConfig.model_validate({"data": str(data), "epochs": 1, "seed": 0, "network": net,
                                      "augment": {"weak_shift_px": 1.0, "strong_shift_px": 3.0}})
    train(cfg, tmp_path / "alone", progress=True)
    train_pack([cfg, cfg.model_copy(update={"seed": 1})], [tmp_path / "p0", tmp_path / "p1"], progress=True)
    pretrain(PretrainConfig(data=str(data), out=str(tmp_path / "pre.pt"), epochs=1, network=net), progress=True)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


def test_every_bar_is_drawn_through_the_progress_helper():
    """No module builds rich's Progress (or track) itself: each would draw on stdout's console."""
    import re
    from pathlib import Path

    import sslbench

    root = Path(sslbench.__file__).parent
    direct = [str(p.relative_to(root)) for p in root.rglob("*.py") if p.name != "progress.py"
              and re.search(r"from rich\.progress import[^\n]*\b(Progress|track)\b(?!Column)", p.read_text())]
    assert direct == []
