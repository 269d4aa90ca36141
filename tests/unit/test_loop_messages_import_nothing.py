"""What the service sends the real-time loop unpickles there without importing anything.

The loop's channel resolves names only in modules already loaded (rakcd.ipc.channel
NoImportUnpickler): each message kind the service sends — Init for each kind of robot model
(analytic, DH, URDF), StartJob for every example job, LiveStart — is pickled here and unpickled
in a fresh interpreter that has imported only what the loop process imports
(``rakcd.daemon.loop.process``); it must succeed there and import no further module.
"""

from __future__ import annotations

import importlib.metadata
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rakcd.core.motion.live import LiveLimits
from rakcd.daemon.config.load import Config
from rakcd.daemon.service.looplink import loop_settings
from rakcd.io.jobs import load_job
from rakcd.io.robots import load_robot
from rakcd.ipc.channel import loads
from rakcd.ipc.messages import Init, LivePlan, LiveStart, StartJob
from rakcd.ipc.samples import compile_job

REPO = Path(__file__).resolve().parents[2]
CHILD = """
import pickle, sys
import rakcd.daemon.loop.process
from rakcd.ipc.channel import loads
before = set(sys.modules)
blobs = pickle.load(open(sys.argv[1], "rb"))
for name, blob in blobs:
    obj = loads(blob)
    assert type(obj).__name__ in ("Init", "StartJob", "LiveStart"), (name, type(obj))
new = sorted(set(sys.modules) - before)
print("new modules:", new)
sys.exit(1 if new else 0)
"""


def _robots() -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = [(r, load_robot(r)) for r in ("puma562", "puma562_extra_link", "iiwa14")]
    try:
        erd = Path(importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots"))
    except importlib.metadata.PackageNotFoundError:
        return out
    panda = erd / "panda_description/urdf/panda.urdf"
    if panda.exists():
        out.append(("urdf panda", load_robot({"urdf": str(panda), "base": "panda_link0",
                                               "tip": "panda_link8"})))
    return out


def _blobs() -> list[tuple[str, bytes]]:
    def dump(m: object) -> bytes:
        return pickle.dumps(m, protocol=pickle.HIGHEST_PROTOCOL)
    out = []
    for name, robot in _robots():
        out.append((f"Init {name}", dump(Init(settings=loop_settings(Config()), robot=robot,
                                              n_servo=int(robot.servo_joints), notify_env={},
                                              log_level=20, nice=None))))
    for f in sorted((REPO / "examples").glob("*.yaml")):
        if f.name == "rakcd.yaml":
            continue
        job = load_job(f)
        n = int(job.robot.n)
        th = np.zeros(n)
        plan, fd = compile_job(job, th, 0.002)
        os.close(fd)
        out.append((f"StartJob {f.name}", dump(StartJob(id=1, plan=plan, serial=1, run_id="r",
                                                        theta0=tuple(th)))))
    job = load_job(REPO / "examples" / "iiwa14_tool_down_paper.yaml")
    r = job.robot
    n = int(r.n)
    limits = LiveLimits(q_min=np.asarray(r.q_min, float)[:n], q_max=np.asarray(r.q_max, float)[:n],
                        qd_max=np.asarray(r.qd_max, float)[:n], qdd_max=np.asarray(r.qdd_max, float)[:n])
    plan = LivePlan(name="live", posture=job.posture(), criterion=job.make_criterion(),
                    params=job.params, theta0=np.zeros(n), period=0.002, limits=limits)
    out.append(("LiveStart", dump(LiveStart(id=2, plan=plan, serial=2, run_id="l",
                                            theta0=(0.0,) * n))))
    return out


def test_every_message_to_the_loop_unpickles_there_without_an_import(tmp_path: Path) -> None:
    blobs = _blobs()
    assert len(blobs) >= 9
    for _, blob in blobs:        # here, where everything is loaded, they round-trip
        assert loads(blob) is not None
    path = tmp_path / "blobs.pickle"
    path.write_bytes(pickle.dumps(blobs))
    r = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_a_message_naming_a_module_not_loaded_is_refused_not_imported() -> None:
    """``this`` (the standard library's Zen, printed by its top level) named by a message: refused,
    and not imported."""
    if "this" in sys.modules:
        pytest.skip("the module 'this' is already loaded in this process")
    evil = b"\x80\x04\x8c\x04this\x94\x8c\x01s\x94\x93\x94."   # STACK_GLOBAL this.s
    with pytest.raises(pickle.UnpicklingError, match="never imports"):
        loads(evil)
    assert "this" not in sys.modules
    assert loads(pickle.dumps({"a": (1, 2.5)}, protocol=pickle.HIGHEST_PROTOCOL)) == {"a": (1, 2.5)}
