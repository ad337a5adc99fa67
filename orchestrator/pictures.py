"""Pictures for the reports: what the robot saw, what it felt, what it predicted.

- ``fig_camera_view``: the range image with the perceived objects' boxes and their voxels
  projected onto it, the voxels coloured by what the robot made of them (handle, body,
  touched). Projection goes through the robot's own camera calibration and the frame's
  intrinsics, as the robot would draw it; never through the simulator's camera pose.
- ``fig_wrench_pushes``: the wrist wrench of a guided grasp over time, with the caregiver's
  pushes (ground truth, for the reader) shaded under it.
- ``fig_effects``: predicted against actual object displacement of the exploration, per
  behaviour and axis, around the identity line.
Every figure draws its legend.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

BODY, HANDLE, TOUCHED = 0, 1, 2
LABEL_STYLE = {BODY: ("body voxels", "#7fb3ff"), HANDLE: ("handle voxels", "#ff3b30"),
               TOUCHED: ("touched voxels", "#ffd60a")}
_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6),
          (5, 7), (6, 7)]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def camera_view(frame: dict | None, cal: dict | None) -> dict | None:
    """What a report needs to draw the camera view: the range image, the intrinsics, and
    the robot's own camera calibration (None where it has none)."""
    if not frame or "range" not in frame:
        return None
    return {"range": np.asarray(frame["range"], dtype=np.float32),
            **{k: float(frame[k]) for k in ("fx", "fy", "cx", "cy")},
            "transform": (np.asarray(cal["transform"], dtype=np.float64)
                          if cal and cal.get("calibrated") else None)}


def project(points: np.ndarray, cam_to_robot: np.ndarray | None, intr: Mapping[str, float]
            ) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (u, v) of robot-frame points and a mask of those in front of the camera.
    ``cam_to_robot`` None: the points are in the camera frame already (uncalibrated)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if cam_to_robot is not None:
        m = np.asarray(cam_to_robot, dtype=np.float64)
        p = (p - m[:3, 3]) @ m[:3, :3]  # R^T (p - t), row-wise
    z = p[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    uv = np.stack([intr["fx"] * p[:, 0] / zs + intr["cx"],
                   intr["fy"] * p[:, 1] / zs + intr["cy"]], axis=1)
    return uv, front


def box_corners(center: np.ndarray, extent: np.ndarray) -> np.ndarray:
    """The 8 corners of an axis-aligned box, bit k of the index choosing +/- on axis k."""
    signs = np.array([[(i >> k) & 1 for k in range(3)] for i in range(8)], dtype=np.float64)
    return np.asarray(center, np.float64) + (signs - 0.5) * np.asarray(extent, np.float64)


def fig_camera_view(path: Path, frame: Mapping[str, Any], cam_to_robot: np.ndarray | None,
                    objects: Sequence[Mapping[str, Any]], voxels: np.ndarray | None = None,
                    labels: np.ndarray | None = None, title: str = "") -> Path:
    """The range image with boxes and voxels over it (see the module docstring)."""
    plt = _plt()
    rng = np.asarray(frame["range"], dtype=np.float64)
    h, w = rng.shape
    intr = {k: float(frame[k]) for k in ("fx", "fy", "cx", "cy")}
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * h / w + 0.6))
    shown = np.where(rng > 0, rng, np.nan)
    im = ax.imshow(shown, cmap="gray_r", interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02, label="range (m)")
    handles = []
    if voxels is not None and len(voxels):
        uv, front = project(voxels, cam_to_robot, intr)
        lab = np.zeros(len(uv), dtype=int) if labels is None else np.asarray(labels, int)
        for value, (name, colour) in LABEL_STYLE.items():
            sel = front & (lab == value)
            if sel.any():
                handles.append(ax.scatter(uv[sel, 0], uv[sel, 1], s=6, c=colour,
                                          label=f"{name} ({int(sel.sum())})", linewidths=0))
    box_drawn = False
    for o in objects:
        corners = box_corners(o["center"], o["extent"])
        uv, front = project(corners, cam_to_robot, intr)
        if not front.all():
            continue
        for a, b in _EDGES:
            (line,) = ax.plot(uv[[a, b], 0], uv[[a, b], 1], color="#00c7be", lw=1.2,
                              label=None if box_drawn else "perceived box")
            if not box_drawn:
                handles.append(line)
                box_drawn = True
        top = uv.min(axis=0)
        ax.text(top[0], top[1] - 3, f"#{o.get('id', '?')}", color="#00c7be", fontsize=9)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if handles:
        ax.legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.8)
    ax.set_title(title or "camera view: perceived objects and voxels", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_wrench_pushes(path: Path, t: np.ndarray, wrench: np.ndarray,
                      push_t: np.ndarray | None = None, push_force: np.ndarray | None = None,
                      title: str = "") -> Path:
    """Wrist force (N) and torque (N·m) over sim time; the caregiver's push force below."""
    plt = _plt()
    t = np.asarray(t, dtype=np.float64)
    wr = np.asarray(wrench, dtype=np.float64).reshape(-1, 6)
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.5), sharex=True)
    for i, name in enumerate("xyz"):
        axes[0].plot(t, wr[:, i], lw=1, label=f"F{name}")
        axes[1].plot(t, wr[:, 3 + i], lw=1, label=f"T{name}")
    axes[0].set_ylabel("wrist force (N)")
    axes[1].set_ylabel("wrist torque (N·m)")
    if push_t is not None and push_force is not None and len(push_t):
        pf = np.asarray(push_force, dtype=np.float64).reshape(-1, 3)
        mag = np.linalg.norm(pf, axis=1)
        axes[2].fill_between(np.asarray(push_t, np.float64), 0, mag, color="#ff9f0a",
                             alpha=0.5, step="post", label="caregiver push |F|")
        for ax in axes[:2]:
            on = np.asarray(push_t)[mag > 0]
            if len(on):
                ax.axvspan(on.min(), on.max(), color="#ff9f0a", alpha=0.08,
                           label="caregiver pushing")
    else:
        axes[2].text(0.5, 0.5, "no caregiver push recorded", ha="center", va="center",
                     transform=axes[2].transAxes)
    axes[2].set_ylabel("push (N)")
    axes[2].set_xlabel("sim time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=3)
    axes[0].set_title(title or "guided grasp: what the wrist felt", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_effects(path: Path, rows: Sequence[Mapping[str, Any]], title: str = "") -> Path:
    """Predicted vs actual displacement (m) per axis; one colour per behaviour."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.8))
    behaviours = sorted({str(r["behavior"]) for r in rows})
    colours = dict(zip(behaviours, ("#0a84ff", "#ff375f", "#30d158", "#bf5af2"),
                       strict=False))
    lim = 0.05
    for r in rows:
        lim = max(lim, float(np.nanmax(np.abs(np.r_[r["predicted"], r["actual"]]))))
    lim *= 1.1
    for k, name in enumerate("xyz"):
        ax = axes[k]
        ax.plot([-lim, lim], [-lim, lim], color="0.6", lw=1, label="prediction = outcome")
        for b in behaviours:
            sel = [r for r in rows if str(r["behavior"]) == b]
            ax.scatter([float(r["actual"][k]) for r in sel],
                       [float(r["predicted"][k]) for r in sel], s=16, c=colours.get(b, "k"),
                       label=f"{b} ({len(sel)})")
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel(f"actual d{name} (m)")
        ax.set_ylabel(f"predicted d{name} (m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(title or "effect model: predicted against actual object displacement",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
