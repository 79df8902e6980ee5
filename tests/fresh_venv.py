"""quadftc built as a wheel from a copy of this checkout and installed into a fresh virtual
environment, as a user installs it, for test_plugin_package.py.

The fresh environment's own pip builds the wheel (in an isolated build environment with the
``[build-system]`` requirements, from pip's configured indexes), then installs it with its
dependencies from those indexes: nothing of the test environment is used.

It installs with ``--no-compile``: pip's byte-compiling of every installed module (scipy,
numba, cvxpy and the rest) took half the install's time here, and Python compiles (and caches)
what it imports anyway; the commands run without ``PYTHONDONTWRITEBYTECODE``, so that it does.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: the Python the fresh environments are made with: the interpreter's own, not the test venv's
BASE_PYTHON = Path(sysconfig.get_config_var("BINDIR")) / "python3"


def run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 600) -> str:
    """Run ``cmd`` (at most ``timeout`` seconds); its standard output, or an assertion naming the
    command and its output."""
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(cmd)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def install_quadftc(root: Path, also: tuple[str, ...] = ()) -> tuple[Path, dict[str, str]]:
    """(the fresh environment's bin folder, the environment variables to run it with), built
    under ``root``: quadftc's dependencies, and the requirements ``also``, are installed from
    pip's configured indexes."""
    # PYTHONDONTWRITEBYTECODE (set on some CI runners) dropped, as a user's shell has it: each
    # command in the fresh environment would otherwise compile every module it imports again
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONDONTWRITEBYTECODE")
    }
    env["QUADFTC_CACHE_DIR"] = str(root / "cache")
    # build from a copy, so that setuptools' build/ folder is not left in the checkout
    src = root / "src"
    shutil.copytree(
        REPO,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv*", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", "out"
        ),
    )
    venv = root / "venv"
    run([str(BASE_PYTHON), "-m", "venv", str(venv)], cwd=root, env=env)
    bin_dir = venv / "bin"
    python = str(bin_dir / "python")
    dist = root / "dist"
    run([python, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
        cwd=root, env=env, timeout=900)  # fmt: skip
    (wheel,) = dist.glob("quadftc-*.whl")
    run([python, "-m", "pip", "install", "-q", "--no-compile", str(wheel), *also], cwd=root,
        env=env, timeout=1800)  # fmt: skip
    return bin_dir, env
