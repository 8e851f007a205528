"""pyproject.toml's floors and .ci/lowest.txt, the pins that .ci/lowest tests them at, stay in step."""

from __future__ import annotations

import re
import shlex
import subprocess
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


def readme_command(heading: str, readme: Path) -> str:
    """What .ci/readme.sh's readme_block reads under `heading` of `readme` (run in bash, as CI runs it)."""
    script = f". {ROOT / '.ci' / 'readme.sh'}; readme_block {shlex.quote(heading)}"
    done = subprocess.run(["bash", "-c", script], cwd=readme.parent, capture_output=True, text=True, check=True)
    return done.stdout.strip()


def test_ci_reads_the_readme_commands(tmp_path):
    assert readme_command("set up", ROOT / "README.md") == "pip install torch==2.13.0 -e '.[dev]'"
    assert readme_command("test", ROOT / "README.md") == "python3 -m pytest -q"
    # the first command of the first block under the heading: not another heading that starts with the word
    # ("Testing data", with a block of its own), a comment or blank line in the block, a later block or another
    # section's block
    (tmp_path / "README.md").write_text(
        "# x\n## Testing data\n```bash\nnot-the-data\n```\n## Test (one command)\n\n```bash\n\n"
        "# run everything\n#quick\nrun-tests --fast\nother\n```\n```bash\nnot-this\n```\n"
        "## Set up\n```\ninstall-it\n```\n## Usage\n")
    assert readme_command("test", tmp_path / "README.md") == "run-tests --fast"
    assert readme_command("set up", tmp_path / "README.md") == "install-it"
    assert readme_command("usage", tmp_path / "README.md") == ""
    assert readme_command("deploy", tmp_path / "README.md") == ""


def test_both_ci_scripts_take_the_readme_commands_from_one_place():
    for name in ("run", "lowest"):
        script = (ROOT / ".ci" / name).read_text()
        assert ". .ci/readme.sh" in script and "readme_block" in script and "awk" not in script, name
    lowest = (ROOT / ".ci" / "lowest").read_text()
    assert "-c .ci/lowest.txt" in lowest and "pip check" in lowest
