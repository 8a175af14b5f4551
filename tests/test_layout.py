"""The layout rules of docs/ARCHITECTURE.md: one installed top-level name, every package in
the distribution, and the import directions between concerns."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.procs import REPO

FOLDERS = {"planner": "twr.planner", "services": "twr.services", "simulator": "twr.simulator"}
DAEMONS = ("twr.services.planner_service", "twr.services.monitor", "twr.services.router",
           "twr.services.ros2_bridge", "twr.services.navigator", "twr.simulator")
PROTOCOLS = ("twr.services.wire", "twr.services.ros2")


def within(name: str, packages: tuple[str, ...]) -> bool:
    """Whether module ``name`` is one of ``packages`` or inside one (``twr.services.ros2``
    holds ``twr.services.ros2.node``, not ``twr.services.ros2_bridge``)."""
    return any(name == p or name.startswith(p + ".") for p in packages)


def module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    parts[0] = FOLDERS[parts[0]]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def sources() -> list[Path]:
    return sorted(p for folder in FOLDERS for p in (REPO / folder).rglob("*.py"))


def imports(path: Path) -> set[str]:
    """Absolute names of the modules a source file imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    in_package = path.relative_to(REPO).parts[0] in FOLDERS
    me = module_name(path) if in_package else path.stem
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)
    return out


def test_every_package_is_in_the_distribution() -> None:
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert conf["package-dir"] == {v: k for k, v in FOLDERS.items()}
    found = {module_name(p) for p in sources() if p.name == "__init__.py"}
    assert set(conf["packages"]) == found


def test_nothing_imports_the_folders_by_their_own_names() -> None:
    files = sources() + sorted((REPO / "tests").glob("*.py")) + sorted(
        (REPO / "bench").glob("*.py"))
    bad = [(str(p.relative_to(REPO)), name) for p in files for name in imports(p)
           if name.split(".")[0] in FOLDERS]
    assert not bad


@pytest.mark.parametrize("path", sources(), ids=lambda p: str(p.relative_to(REPO)))
def test_import_directions(path: Path) -> None:
    me = module_name(path)
    names = imports(path)
    if within(me, ("twr.planner",)):  # the pure core
        assert not {n for n in names if n.split(".")[0] in ("zenoh", "matplotlib", "pybullet",
                                                            "sqlite3", "rosbags")
                    or within(n, ("twr.services", "twr.simulator"))}
    if within(me, PROTOCOLS):
        assert not {n for n in names if within(n, DAEMONS + ("twr.services.tools",))}
    for daemon in DAEMONS:
        if within(me, (daemon,)):
            others = tuple(d for d in DAEMONS if d != daemon)
            assert not {n for n in names if within(n, others)}


def run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_only_twr_is_installed(tmp_path: Path) -> None:
    for name in FOLDERS:  # from outside the checkout: the generic names are not importable
        res = run(f"import {name}", tmp_path)
        assert res.returncode != 0 and "ModuleNotFoundError" in res.stderr, (name, res.stderr)
    assert run("import twr.planner, twr.services.wire, twr.simulator", tmp_path).returncode == 0


def test_the_core_and_the_wire_load_no_daemon_and_no_zenoh(tmp_path: Path) -> None:
    res = run("import sys, twr.planner, twr.services.wire.goals, twr.services.wire.references,"
              " twr.services.wire.stop; print(sorted(m for m in sys.modules if m == 'zenoh'"
              " or m.startswith(('matplotlib', 'pybullet', 'twr.services.planner_service',"
              " 'twr.services.monitor', 'twr.simulator'))))", tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_no_merge_conflict_markers() -> None:
    """No tracked text file holds a merge's conflict markers (two once landed in README.md
    and docs/BENCHMARKS.md, each side's lines kept between them)."""
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    if not files:
        pytest.skip("not a git checkout")
    bad = []
    for name in files:
        path = REPO / name
        if path.suffix not in {".py", ".md", ".toml", ".yaml", ".yml", ".json", ".txt", ""}:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if line.startswith(("<<<<<<< ", ">>>>>>> ")):
                bad.append(f"{name}:{n}")
    assert not bad, f"conflict markers at {bad}"
