"""The layers of the tree (issue 17), enforced: the import-linter contracts of pyproject.toml
(``[tool.importlinter]``) hold, every module of ``rakcd`` is either a shell or listed in the
core's contract, and sim-puma without ``--robot`` loads nothing of rakcd.

The contracts: ``protocol`` imports nothing of ours; the core (rakcd outside the shells) imports
no shell, no socket, thread, process or subprocess module, directly or through another of our
modules; ``sim_puma`` imports ``protocol`` only (its one lazy import of ``rakcd.robots`` for
``--robot`` is declared). The real-time process's own import set is pinned separately, by
``tests/test_two_process.py::test_the_real_time_process_imports_only_what_the_loop_needs``.
"""

from __future__ import annotations

import pkgutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("importlinter", reason="the test extra (pip install -e '.[test]') has import-linter")

REPO = Path(__file__).resolve().parent.parent
#: the shells: packages and modules of rakcd that may do I/O, spawn, listen and thread
SHELLS = ("rakcd.daemon", "rakcd.cli", "rakcd.testing", "rakcd.testbed", "rakcd.simulate")


def _contracts() -> dict[str, dict]:
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["id"]: c for c in conf["contracts"]}


def _is_shell(name: str) -> bool:
    return any(name == s or name.startswith(s + ".") for s in SHELLS)


def test_the_import_contracts_hold() -> None:
    code = "import sys; from importlinter.cli import lint_imports_command; lint_imports_command()"
    r = subprocess.run([sys.executable, "-c", code, "--no-cache", "pyproject.toml"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "3 kept, 0 broken" in r.stdout, r.stdout[-2000:]


def test_every_module_of_rakcd_is_a_shell_or_in_the_core_contract() -> None:
    import rakcd

    core = set(_contracts()["core"]["source_modules"])
    top = {f"rakcd.{m.name}" for m in pkgutil.iter_modules(rakcd.__path__)}
    unplaced = sorted(m for m in top if not _is_shell(m) and m not in core)
    assert not unplaced, f"place these in pyproject's core contract or make them shells: {unplaced}"
    gone = sorted(m for m in core if m not in top)
    assert not gone, f"the core contract lists modules that do not exist: {gone}"
    forbidden = set(_contracts()["core"]["forbidden_modules"])
    assert {"rakcd.daemon", "rakcd.cli", "socket", "threading", "subprocess", "multiprocessing"} <= forbidden


def test_sim_puma_without_robot_loads_nothing_of_rakcd() -> None:
    code = ("import sys\n"
            "import sim_puma.main, sim_puma.arm\n"
            "sim_puma.arm.puma()\n"
            "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] == 'rakcd')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    assert out == []
