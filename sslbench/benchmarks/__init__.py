"""``sslbench bench``: the speed and size figures that the issues set targets for.

Each stage ships ``sslbench/<stage>/bench.py`` with ``run(quick: bool) -> list[Figure]`` (or
``run(quick, device=None)`` where the figures depend on the device); this module collects them. ``quick`` keeps the whole benchmark to about a minute.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass
from typing import Callable


@dataclass
class Figure:
    """One measured figure: its value and unit, the target as text, and whether it is met."""

    name: str
    value: float
    unit: str
    target: str
    ok: bool | None  # None: reported only, no target
    detail: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


#: Modules whose ``run(quick)`` contributes figures, in the order of the data flow.
MODULES = (
    "sslbench.dataset.bench",
    "sslbench.ingest.bench",
    "sslbench.sim.bench",
    "sslbench.train.bench",
    "sslbench.ssl.bench",
    "sslbench.runner.bench",
)


def available_modules() -> list[str]:
    found = []
    for name in MODULES:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and name.startswith(exc.name):
                continue
            raise
        found.append(name)
    return found


def run_all(quick: bool, only: str | None = None, on_module: Callable[[str], None] | None = None,
            device: str | None = None) -> list[Figure]:
    """Every module's figures; ``device`` goes to the modules whose ``run`` takes one (``run(quick, device)``:
    the training and SSL figures, and the GPU-only ones on ``cuda``)."""
    import inspect

    figures: list[Figure] = []
    for name in available_modules():
        short = name.split(".")[1]
        if only and only != short:
            continue
        if on_module:
            on_module(short)
        run = importlib.import_module(name).run
        takes_device = "device" in inspect.signature(run).parameters
        figures.extend(run(quick, device=device) if takes_device else run(quick))
    return figures
