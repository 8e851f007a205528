"""Committed reports are made by the code they sit beside.

Every ``reports/**/report.json`` names in its provenance the commit(s) its runs were made at (``git_commit``)
and the commit the report was written at (``report_git_commit``). The test fails when ``sslbench/`` or
``recipes/`` differ between any of those commits and HEAD (``git diff --quiet PROV HEAD -- sslbench recipes``):
the committed numbers would then not be what the current code gives.

To make it pass, regenerate the reports on the current code from fresh run directories and commit them
(changes to reports/, README or docs alone keep it passing):

    sslbench ablate --grid recipes/quick.yaml --runs-dir runs/quick --report reports/quick
    sslbench online --recipe recipes/online.yaml --runs-dir runs/online --workers 2 --report reports/online

The test skips outside a git checkout, and in a shallow clone that lacks a provenance commit.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ("sslbench", "recipes")
SHA = re.compile(r"\b[0-9a-f]{40}\b")


def git(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=30, check=False)


def in_git_checkout(repo: Path) -> bool:
    try:
        out = git(repo, "rev-parse", "--show-toplevel")
    except (OSError, subprocess.SubprocessError):
        return False
    return out.returncode == 0 and Path(out.stdout.strip()).resolve() == repo.resolve()


def provenance_commits(report_json: Path) -> list[str]:
    """The full commit ids a report names: its runs' ``git_commit`` and its own ``report_git_commit``, in the
    report and in each group of a mixed runs directory."""
    def walk(summary: dict) -> list[str]:
        p = summary.get("provenance") or {}
        found = [*(p.get("git_commit") or []), p.get("report_git_commit") or ""]
        out = [m for text in found for m in SHA.findall(str(text))]
        for g in (summary.get("groups") or {}).values():
            out += walk(g)
        return out

    return list(dict.fromkeys(walk(json.loads(report_json.read_text(encoding="utf-8")))))


def stale_paths(repo: Path, commit: str, paths=CHECKED) -> list[str] | None:
    """The files under ``paths`` that differ between ``commit`` and HEAD ([] when none); None when the commit is
    not in this clone."""
    if git(repo, "cat-file", "-e", f"{commit}^{{commit}}").returncode != 0:
        return None
    if git(repo, "diff", "--quiet", commit, "HEAD", "--", *paths).returncode == 0:
        return []
    return git(repo, "diff", "--name-only", commit, "HEAD", "--", *paths).stdout.split()


def committed_reports(repo: Path) -> list[Path]:
    tracked = git(repo, "ls-files", "--", "reports").stdout.split()
    return sorted(repo / p for p in tracked if p.endswith("report.json"))


def check(repo: Path) -> list[str]:
    """One line per committed report whose provenance commit differs from HEAD in sslbench/ or recipes/."""
    problems = []
    shallow = git(repo, "rev-parse", "--is-shallow-repository").stdout.strip() == "true"
    for rj in committed_reports(repo):
        commits = provenance_commits(rj)
        rel = rj.relative_to(repo)
        if not commits:
            continue  # a report without a provenance commit (not a git checkout when it was made)
        for c in commits:
            paths = stale_paths(repo, c)
            if paths is None:
                if shallow:
                    pytest.skip(f"shallow clone: {c[:12]} ({rel}) is not here")
                problems.append(f"{rel}: provenance commit {c[:12]} is not in this repository")
            elif paths:
                shown = ", ".join(paths[:5]) + (f" and {len(paths) - 5} more" if len(paths) > 5 else "")
                problems.append(f"{rel}: made at {c[:12]}, which differs from HEAD in {shown}")
    return problems


def test_committed_reports_match_head():
    if not in_git_checkout(ROOT):
        pytest.skip("not a git checkout")
    reports = committed_reports(ROOT)
    if not reports:
        pytest.skip("no committed reports")
    problems = check(ROOT)
    assert not problems, ("committed reports are stale; regenerate them on this code (see this test's docstring):\n"
                          + "\n".join(problems))


# ------------------------------------------------------------------------- the check itself, on a toy repo


def _commit(repo: Path, files: dict[str, str], message: str) -> str:
    for rel, text in files.items():
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        (repo / rel).write_text(text)
    assert git(repo, "add", "-A").returncode == 0
    out = git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", message)
    assert out.returncode == 0, out.stderr
    return git(repo, "rev-parse", "HEAD").stdout.strip()


def _report(commit: str, report_commit: str | None = None, groups: dict | None = None) -> str:
    summary = {"provenance": {"git_commit": [commit], "report_git_commit": report_commit}}
    if groups:
        summary["groups"] = groups
    return json.dumps(summary)


@pytest.fixture
def toy(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    if git(repo, "init", "-q").returncode != 0:
        pytest.skip("git is not available")
    first = _commit(repo, {"sslbench/a.py": "x = 1\n", "recipes/r.yaml": "a: 1\n", "README.md": "hi\n"}, "code")
    return repo, first


def test_check_passes_when_only_reports_and_docs_changed(toy):
    repo, first = toy
    _commit(repo, {"reports/quick/report.json": _report(first, first), "README.md": "table\n"}, "report")
    assert in_git_checkout(repo) and check(repo) == []


def test_check_fails_when_code_or_recipes_changed(toy):
    repo, first = toy
    _commit(repo, {"reports/quick/report.json": _report(first)}, "report")
    _commit(repo, {"sslbench/a.py": "x = 2\n"}, "code change")
    assert check(repo) == [f"reports/quick/report.json: made at {first[:12]}, which differs from HEAD in sslbench/a.py"]
    second = git(repo, "rev-parse", "HEAD").stdout.strip()
    _commit(repo, {"reports/quick/report.json": _report(second, second)}, "regenerated")
    assert check(repo) == []  # regenerating on the current code makes it pass
    _commit(repo, {"recipes/r.yaml": "a: 2\n"}, "recipe change")
    assert check(repo)[0].endswith("differs from HEAD in recipes/r.yaml")


def test_check_reads_groups_and_unknown_commits(toy):
    repo, first = toy
    unknown = "0" * 40
    text = _report(first, groups={"recipe-a": json.loads(_report(unknown))})
    _commit(repo, {"reports/mixed/report.json": text}, "report")
    assert provenance_commits(repo / "reports/mixed/report.json") == [first, unknown]
    assert check(repo) == [f"reports/mixed/report.json: provenance commit {unknown[:12]} is not in this repository"]


def test_a_report_without_a_commit_is_not_checked(toy):
    repo, _ = toy
    _commit(repo, {"reports/x/report.json": json.dumps({"provenance": {"git_commit": ["unknown (current; ...)"]}})},
            "report")
    assert check(repo) == []
