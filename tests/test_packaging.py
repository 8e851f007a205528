"""pyproject.toml's floors and .ci/lowest.txt, the pins that .ci/lowest tests them at, stay in step."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent


def floors() -> dict[str, Requirement]:
    """Every runtime and dev dependency of pyproject.toml, by canonical name."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["dev"]]
    return {canonicalize_name(r.name): r for r in reqs}


def pins() -> dict[str, Version]:
    out = {}
    for line in (ROOT / ".ci" / "lowest.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = re.fullmatch(r"([A-Za-z0-9_.-]+)==(\S+)", line).groups()
            out[canonicalize_name(name)] = Version(version)
    return out


def floor_of(req: Requirement) -> Version:
    lows = [Version(s.version) for s in req.specifier if s.operator == ">="]
    assert len(lows) == 1, f"{req}: a dependency states one floor (>=)"
    return lows[0]


def test_every_dependency_is_pinned_at_its_floor():
    deps, pinned = floors(), pins()
    assert set(pinned) == set(deps), (sorted(set(deps) - set(pinned)), sorted(set(pinned) - set(deps)))
    for name, req in deps.items():
        low, pin = floor_of(req), pinned[name]
        assert req.specifier.contains(pin), f"{name} {pin} is outside {req.specifier}"
        # the floor's own release: 4.8 -> 4.8.0.76, 3.0 -> 3.0.8, but not 3.2.6 -> 3.2.7
        assert pin.release[:len(low.release)] == low.release, f"{name}: pinned {pin}, the floor is {low}"


def test_the_lowest_script_uses_the_pins_and_the_readme_test_command():
    script = (ROOT / ".ci" / "lowest").read_text()
    assert "-c .ci/lowest.txt" in script and "pip check" in script
    assert "README.md" in script  # the test command is read from the README, as .ci/run reads it
