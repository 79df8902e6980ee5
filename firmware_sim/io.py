"""Saving a run: ``run.npz`` holds every logged field of :data:`firmware_sim.kernel.LOG_FIELDS`
(arrays of shape (N, T, width)), ``summary.json`` the figures ``quadftc run`` prints."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from firmware_sim import kernel as K


def save_run(res: Any, out: Path, summary: dict[str, Any]) -> Path:
    """Write ``run.npz`` and ``summary.json`` into ``out`` (created if missing); return ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    arrays = {name: res.log[:, :, K.LOG_SLICES[name]] for name, _ in K.LOG_FIELDS}
    arrays["metrics"] = res.metrics
    arrays["seeds"] = np.asarray(res.seeds)
    np.savez_compressed(out / "run.npz", **arrays)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return out
