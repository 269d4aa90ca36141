"""PNG figures like the paper's, from telemetry (offline simulation or a daemon run).

``write_plots(telemetry, out_dir)`` takes a dict of arrays (SI): ``t`` (N), ``e``/``xd``/``x`` (N, m),
``q`` (N or N+1, n), optional ``q_meas`` (N, n), ``qd`` (N, n), ``h_norm``, ``k_norm``, ``det_j``,
``beta``, ``w``; and ``row_names``/``row_units`` lists. Missing keys skip their figure.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _finite(a) -> bool:
    a = np.asarray(a, dtype=float)
    return a.size > 0 and bool(np.isfinite(a).any())


def write_plots(telemetry: dict, out_dir: Path | str, robot=None, title: str = "") -> list[Path]:
    """Write errors.png, desired_actual.png, joints.png, joint_speeds.png, norms.png, det_j.png, trace.png."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(telemetry["t"], dtype=float)
    names = list(telemetry.get("row_names", []))
    units = list(telemetry.get("row_units", []))
    scale = np.array([1e3 if u == "m" else 180 / math.pi for u in units]) if units else None
    ulab = ["mm" if u == "m" else "deg" for u in units]
    files: list[Path] = []

    def save(fig, name: str) -> None:
        if title:
            fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        files.append(p)

    if "e" in telemetry and scale is not None:
        e = np.asarray(telemetry["e"], float) * scale
        fig, ax = plt.subplots(figsize=(7, 4))
        for r in range(e.shape[1]):
            ax.plot(t, e[:, r], label=f"e {names[r]} ({ulab[r]})")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("error (mm / deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        save(fig, "errors.png")
    if "xd" in telemetry and "x" in telemetry and scale is not None:
        xd = np.asarray(telemetry["xd"], float) * scale
        x = np.asarray(telemetry["x"], float) * scale
        fig, ax = plt.subplots(figsize=(7, 4))
        for r in range(xd.shape[1]):
            line, = ax.plot(t, xd[:, r], "--", label=f"{names[r]} desired ({ulab[r]})")
            ax.plot(t, x[:, r], color=line.get_color(), alpha=0.7)
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        save(fig, "desired_actual.png")
    if "q" in telemetry:
        q = np.degrees(np.asarray(telemetry["q"], float))
        q = q[-len(t):]
        fig, ax = plt.subplots(figsize=(7, 4))
        for j in range(q.shape[1]):
            ax.plot(t, q[:, j], label=f"theta{j + 1} commanded")
        if "q_meas" in telemetry:
            qm = np.degrees(np.asarray(telemetry["q_meas"], float))[-len(t):]
            for j in range(qm.shape[1]):
                ax.plot(t, qm[:, j], ":", color="k", alpha=0.5, label="measured" if j == 0 else None)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("joint angle (deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        save(fig, "joints.png")
        qd = telemetry.get("qd")
        qd = np.degrees(np.asarray(qd, float)) if qd is not None else np.gradient(q, t, axis=0) if len(t) > 1 else None
        if qd is not None:
            fig, ax = plt.subplots(figsize=(7, 4))
            for j in range(qd.shape[1]):
                ax.plot(t, qd[:, j], label=f"dtheta{j + 1}/dt")
            ax.set_xlabel("t (s)")
            ax.set_ylabel("joint speed (deg/s)")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
            save(fig, "joint_speeds.png")
    if _finite(telemetry.get("h_norm", [])) or _finite(telemetry.get("k_norm", [])):
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        if _finite(telemetry.get("h_norm", [])):
            a1.plot(t, telemetry["h_norm"])
        a1.set_ylabel("||H|| (eq 10)")
        a1.grid(True, alpha=0.3)
        if _finite(telemetry.get("k_norm", [])):
            a2.semilogy(t, np.maximum(np.asarray(telemetry["k_norm"], float), 1e-12))
        a2.set_ylabel("||K||")
        a2.set_xlabel("t (s)")
        a2.grid(True, alpha=0.3)
        save(fig, "norms.png")
    if _finite(telemetry.get("det_j", [])):
        fig, ax = plt.subplots(figsize=(7, 3))
        ax.plot(t, telemetry["det_j"])
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("det J")
        ax.grid(True, alpha=0.3)
        save(fig, "det_j.png")
    if robot is not None and "q" in telemetry:
        q = np.asarray(telemetry["q"], float)
        fig = plt.figure(figsize=(6, 6))
        ax = fig.add_subplot(projection="3d")
        stride = max(1, len(q) // 15)
        for k in list(range(0, len(q), stride)) + [len(q) - 1]:
            kin = robot.kinematics(q[k][: robot.n])
            chain = [np.zeros(3)] + [kin.point(p) for p in ("shoulder", "elbow", "wrist", "plate", "tip", "flange")
                                     if p in kin.points]
            c = np.array(chain) * 1e3
            ax.plot(c[:, 0], c[:, 1], c[:, 2], "-o", ms=2, lw=1, alpha=0.6)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        save(fig, "trace.png")
    return files
