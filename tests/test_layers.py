"""The layers of the tree (issue 17), enforced: the import-linter contracts of pyproject.toml
(``[tool.importlinter]``) hold, every module of ``rakcd`` is either a shell or listed in the
core's contract, and sim-puma without ``--robot`` loads nothing of rakcd.

The contracts: ``protocol`` imports nothing of ours; the core (rakcd outside the shells) imports
no shell, no socket, thread, process or subprocess module, directly or through another of our
modules, and (an AST check: import-linter sees imports, not calls) opens no file; ``sim_puma`` imports ``protocol`` only (its one lazy import of ``rakcd.robots`` for
``--robot`` is declared). The real-time process's own import set is pinned separately, by
``tests/test_two_process.py::test_the_real_time_process_imports_only_what_the_loop_needs``.
"""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("importlinter", reason="the test extra (pip install -e '.[test]') has import-linter")

REPO = Path(__file__).resolve().parent.parent
#: the shells: packages and modules of rakcd that may do I/O, spawn, listen and thread
SHELLS = ("rakcd.daemon", "rakcd.cli", "rakcd.client", "rakcd.jobload", "rakcd.robotload", "rakcd.testing")


def _contracts() -> dict[str, dict]:
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    return {c["id"]: c for c in conf["contracts"]}


def _is_shell(name: str) -> bool:
    return any(name == s or name.startswith(s + ".") for s in SHELLS)


def _core_modules() -> list[str]:
    """Every top-level module of rakcd outside the shells (what the core contract must cover)."""
    import rakcd

    return sorted(n for n in (f"rakcd.{m.name}" for m in pkgutil.iter_modules(rakcd.__path__))
                  if not _is_shell(n))


def _toml(conf: dict) -> str:
    lines = ["[tool.importlinter]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in conf.items() if k != "contracts"]
    for c in conf["contracts"]:
        lines += ["", "[[tool.importlinter.contracts]]"] + [f"{k} = {json.dumps(v)}" for k, v in c.items()]
    return "\n".join(lines) + "\n"


def test_the_import_contracts_hold(tmp_path: Path) -> None:
    """pyproject's contracts, with the core's source modules widened to every module of rakcd
    outside the shells: a new module is checked whether or not pyproject lists it yet."""
    conf = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]
    core = next(c for c in conf["contracts"] if c["id"] == "core")
    core["source_modules"] = _core_modules()
    (tmp_path / "pyproject.toml").write_text(_toml(conf))
    code = "from importlinter.cli import lint_imports_command; lint_imports_command()"
    r = subprocess.run([sys.executable, "-c", code, "--no-cache", str(tmp_path / "pyproject.toml")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert f"{len(conf['contracts'])} kept, 0 broken" in r.stdout, r.stdout[-2000:]


def test_the_core_contract_names_real_modules_and_forbids_the_shells() -> None:
    core = _contracts()["core"]
    gone = sorted(m for m in core["source_modules"] if m not in _core_modules())
    assert not gone, f"the core contract lists modules that are not core modules: {gone}"
    assert {"rakcd.daemon", "rakcd.cli", "socket", "threading", "subprocess",
            "multiprocessing"} <= set(core["forbidden_modules"])


#: calls that open, read, write or list files (``open(...)``, ``Path.read_text`` ...); the core makes none
FILE_CALLS = {"open", "read_text", "read_bytes", "write_text", "write_bytes", "glob", "rglob", "iterdir",
              "mkdir", "unlink", "touch", "savefig"}
#: core modules that may write files, with the reason
WRITES_FILES = {
    "rakcd.plots": "write_plots saves the report's PNG figures into the folder it is given (the "
                   "figures themselves are built in memory); rakc report is its only caller",
    "rakcd.jitlock": "a lock file and a stamp beside numba's own on-disk cache of the kernels (numba "
                     "reads and writes that directory already), so one process compiles at a time",
}


def _core_files() -> dict[str, Path]:
    """Every source file of the core: module name -> path (a package's modules too)."""
    out: dict[str, Path] = {}
    for name in _core_modules():
        path = REPO / Path(*name.split("."))
        if path.is_dir():
            for f in sorted(path.rglob("*.py")):
                out[".".join(f.relative_to(REPO).with_suffix("").parts)] = f
        else:
            out[name] = path.with_suffix(".py")
    return out


def test_the_core_opens_no_file() -> None:
    """The core does no file I/O (issue 17): no module outside the shells calls ``open`` or a
    ``Path`` method that reads, writes or lists files (import-linter sees imports, not calls, so
    this is an AST check); files reach the core as text through a shell's reader (rakcd/jobload.py,
    rakcd/robotload.py, the daemon's uploads). The shipped robot descriptions are package data
    read through the import system (pkgutil.get_data)."""
    import ast

    found = []
    for name, path in _core_files().items():
        if name.split(".__init__")[0] in WRITES_FILES:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call):
                f = node.func
                called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if called in FILE_CALLS:
                    found.append(f"{path.relative_to(REPO)}:{node.lineno} {called}()")
    assert not found, "the core touches files: " + ", ".join(found)
    assert set(WRITES_FILES) <= set(_core_modules())


def test_sim_puma_without_robot_loads_nothing_of_rakcd() -> None:
    code = ("import sys\n"
            "import sim_puma.main, sim_puma.arm\n"
            "sim_puma.arm.puma()\n"
            "print(' '.join(sorted(m for m in sys.modules if m.split('.')[0] == 'rakcd')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    assert out == []
