"""Dataset figures for ``sslbench bench``: split load time, bytes on disk per attempt, files per store."""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

from sslbench.benchmarks import Figure
from sslbench.dataset.store import MAP_CHUNK

RESOLUTION = 128
LOAD_ATTEMPTS = 900
#: ``--quick`` loads a split this size and scales its time to LOAD_ATTEMPTS (load time is linear in
#: the attempts: one chunk read per map per attempt), saying so in the figure's detail.
QUICK_LOAD_ATTEMPTS = 300
ATTEMPTS_PER_EPISODE = 30
NOISE = {"height_std_m": 0.001, "color_std": 2.0}
LOAD_TARGET_S = 2.0
BYTES_TARGET = 60_000


def file_bytes(path: Path) -> tuple[int, int]:
    """(sum of file sizes, bytes allocated on disk) under ``path``."""
    files = [f.stat() for f in path.rglob("*") if f.is_file()]
    return sum(s.st_size for s in files), sum(getattr(s, "st_blocks", 0) * 512 for s in files)


def write_dataset(path: Path, episodes: int, seed: int, noise: dict | None, copies: int = 1) -> int:
    """A synthetic 128x128 store; ``copies`` > 1 appends the generated episodes again under new ids."""
    from sslbench.dataset.store import DatasetStore
    from sslbench.dataset.synthetic import synthetic_episode, synthetic_meta

    meta = synthetic_meta((RESOLUTION, RESOLUTION), seed, noise, episodes=episodes,
                          attempts_per_episode=ATTEMPTS_PER_EPISODE)
    store = DatasetStore.create(path, meta)
    generated = [synthetic_episode(meta, e, ATTEMPTS_PER_EPISODE, seed, False, noise) for e in range(episodes)]
    for copy in range(copies):
        for ep in generated:
            store.append_episode(dataclasses.replace(ep, episode_id=f"{ep.episode_id}-copy{copy}"))
    return store.num_attempts


def bytes_figure(name: str, path: Path, attempts: int, target: bool) -> Figure:
    """Bytes on disk per attempt as ``du`` counts them (allocated filesystem blocks, every file of the store)."""
    size, allocated = file_bytes(path)
    per = allocated / attempts
    return Figure(name=name, value=per / 1000.0, unit="KB/attempt",
                  target=f"<= {BYTES_TARGET / 1000:.0f} KB at 128x128 (allocated)" if target else "reported",
                  ok=(per <= BYTES_TARGET) if target else None,
                  detail=f"{attempts} attempts, all files of the store, allocated in filesystem blocks as du "
                         f"counts; {size / attempts / 1000:.1f} KB of file contents")


def files_figure(path: Path, attempts: int) -> Figure:
    """Files in a store of LOAD_ATTEMPTS attempts (``--quick``: counted in a smaller one, scaled)."""
    files = sum(1 for f in path.rglob("*") if f.is_file())
    value = files * LOAD_ATTEMPTS / attempts
    detail = (f"{files} files in a {attempts}-attempt store with splits ({MAP_CHUNK} attempts per chunk of each "
              f"map array, 1024 per chunk of the small arrays)")
    if attempts != LOAD_ATTEMPTS:
        detail = f"quick: scaled x{LOAD_ATTEMPTS / attempts:g} from {detail}"
    return Figure(name="dataset.files_per_900_attempts", value=float(value), unit="files", target="reported",
                  ok=None, detail=detail)


def run(quick: bool) -> list[Figure]:
    from sslbench.dataset.reader import load_split
    from sslbench.dataset.splits import make_split

    load_attempts = QUICK_LOAD_ATTEMPTS if quick else LOAD_ATTEMPTS
    clean_episodes = 5 if quick else LOAD_ATTEMPTS // ATTEMPTS_PER_EPISODE
    copies = load_attempts // (clean_episodes * ATTEMPTS_PER_EPISODE)
    noisy_episodes = 2 if quick else 10
    with tempfile.TemporaryDirectory(prefix="sslbench-bench-dataset-") as tmp:
        clean = Path(tmp) / "clean"
        noisy = Path(tmp) / "noisy"
        n = write_dataset(clean, clean_episodes, 0, None, copies=copies)
        make_split(clean, train=load_attempts, eval=0, seed=0)
        # every attempt is stored on its own, so copies take as much room as distinct attempts
        figures = [bytes_figure("dataset.bytes_per_attempt", clean, n, True), files_figure(clean, n)]
        n_noisy = write_dataset(noisy, noisy_episodes, 1, NOISE)
        figures.append(bytes_figure("dataset.bytes_per_attempt_noisy", noisy, n_noisy, False))
        start = time.perf_counter()
        tensors = load_split(clean, "train")
        seconds = time.perf_counter() - start
        shape = "x".join(str(s) for s in tensors.states.shape)
        del tensors
        source = "distinct" if copies == 1 else f"{n // copies} distinct, appended {copies}x"
        detail = f"states {shape} float32 from a {n}-attempt store ({source})"
        if load_attempts != LOAD_ATTEMPTS:
            detail = (f"quick: a {load_attempts}-attempt split loaded in {seconds:.2f} s, scaled x"
                      f"{LOAD_ATTEMPTS / load_attempts:g} to {LOAD_ATTEMPTS} (load time is linear in the "
                      f"attempts; the full bench loads 900); {detail}")
            seconds *= LOAD_ATTEMPTS / load_attempts
        figures.insert(0, Figure(name="dataset.load_900_split_s", value=seconds, unit="s",
                                 target=f"< {LOAD_TARGET_S:.0f} s", ok=seconds < LOAD_TARGET_S, detail=detail))
    return figures
