"""Theorem 1 design (firmware_sim.fcs.lmi): structure, the real solve, verification, the cache."""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from firmware_sim import design_cache
from firmware_sim.fcs import lmi
from firmware_sim.fcs.lmi import design as lmi_design
from firmware_sim.model.airframe import Airframe
from firmware_sim.model.errors import ParameterError
from ground_station import observer_design
from ground_station.cli import main as cli_main
from link.cache_dir import cache_root

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def solved() -> lmi.DesignResult:
    """One real solve of the default design (about 3-5 s)."""
    return lmi.design_observer(None, lmi.DEFAULT_OPTIONS, lmi.DEFAULT_DT, relax=False)


@pytest.fixture(scope="module")
def shipped() -> lmi.DesignResult:
    return design_cache.read_design_file(design_cache.shipped_design_path())


class _Solved(Exception):
    """Raised by the patched solver: the cache was not used."""


@pytest.fixture
def no_solver(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*a: object, **k: object) -> None:
        raise _Solved

    monkeypatch.setattr(design_cache, "design_observer", boom)
    monkeypatch.setattr(lmi_design, "_solve_lmi", boom)


# ---- structure --------------------------------------------------------------------------------
def test_observability_and_rank_facts() -> None:
    r = lmi.rank_report(lmi.augmented_system(Airframe().pack()))
    assert r["obsv_rank_Abar_Cbar"] == 22 and r["observable_Abar_Cbar"]
    # the paper's statements after eq. 23: rank(CD) = rank(D) = 6 hold; rank(Cbar Dbar) is 6, not 12
    assert (r["rank_CD"], r["rank_D"], r["rank_Dbar"]) == (6, 6, 16)
    assert r["rank_CbarDbar"] == 6 != r["paper_claims"]["rank_CbarDbar"]
    # Assumption 1 does not hold: (A, B) not controllable, rank(B, F_a) = 4 != rank(B) = 3
    assert r["assumption1_AC_observable"]
    assert not r["assumption1_AB_controllable"] and r["ctrb_rank_A_B"] == 6
    assert (r["rank_B"], r["rank_B_Fa"]) == (3, 4)
    assert r["Fa_in_range_D"]  # why gamma >= 1 with D on every velocity row


def test_augmented_shapes() -> None:
    s = lmi.augmented_system(Airframe().pack())
    assert s.Abar.shape == (22, 22) and s.Bbar.shape == (22, 4)
    assert s.Cbar.shape == (12, 22) and s.Dbar.shape == (22, 16)
    assert s.Ebar.shape == (22, 6)
    # F_s on the velocity rows, F_a on rows x2, x4, x6, x12
    assert np.array_equal(np.nonzero(s.F_s)[0], [1, 3, 5, 7, 9, 11])
    assert np.array_equal(np.nonzero(s.F_a)[0], [1, 3, 5, 11])


def test_options_validation() -> None:
    # the maths raises ParameterError (naming the option); config/ adds the file and key
    with pytest.raises(ParameterError):
        lmi.DesignOptions(gamma=-1.0)
    with pytest.raises(ParameterError):
        lmi.DesignOptions(disk_centre=-10.0, disk_radius=None)
    with pytest.raises(ParameterError):
        lmi.DesignOptions(d_scale=(1.0, 2.0))
    with pytest.raises(ParameterError):
        lmi.DesignOptions(sector_deg=95.0)
    o = lmi.DesignOptions(d_scale=[0, 0, 0, 1, 1, 0])  # type: ignore[arg-type]
    assert o == lmi.DEFAULT_OPTIONS
    assert lmi.DesignOptions.from_dict(o.to_dict()) == o


# ---- solving ----------------------------------------------------------------------------------
def test_default_design_solves_and_verifies(solved: lmi.DesignResult) -> None:
    r = solved
    assert r.status == "verified", r.message
    v = r.verification
    assert v is not None and v.ok and not v.reasons
    o = r.options
    assert v.eig_max_real <= -o.alpha + 1e-6
    assert v.eig_min_real >= o.disk_centre - o.disk_radius - 1e-6
    assert v.hinf_grid <= r.gamma * (1 + lmi.HINF_RTOL)
    assert v.lmi_max_eig < 0 and v.p_min_eig > 0 and v.spectral_radius_d < 1
    assert v.cond_P < 1e5
    assert r.gamma < 0.5  # d lumped into f_a where it is indistinguishable: gamma is meaningful
    # the shipped file is this design (same model hash; same eigenvalue band)
    sh = design_cache.read_design_file(design_cache.shipped_design_path())
    assert sh.model_hash == r.model_hash
    assert sh.verification.eig_max_real == pytest.approx(v.eig_max_real, rel=0.05)


def test_paper_literal_design_is_infeasible() -> None:
    r = lmi.design_observer(None, lmi.DesignOptions.paper(), relax=False)
    assert r.status == "infeasible" and r.P is None
    assert not r.verified


def test_min_gamma_is_one_with_unit_D_and_scales_with_D() -> None:
    """F_a lies in range(D): the DC gain from d to the f_a error is 1, so gamma_min = 1 (and
    d_scale times that). Unconstrained: no region, no Lipschitz term."""
    base = lmi.DesignOptions(
        gamma=None, alpha=0.0, disk_centre=None, disk_radius=None, lipschitz=0.0, d_scale=1.0
    )
    for scale in (1.0, 0.4):
        r = lmi.design_observer(None, base.replace(d_scale=scale), relax=False)
        assert r.gamma == pytest.approx(scale, rel=1e-3)
        # the unconstrained optimum is numerically extreme (docs/paper-notes.md O2: unusable as is)
        assert r.verification is not None and r.verification.cond_P > 1e6


def test_infeasible_returns_relaxation_never_raises() -> None:
    """gamma below the structural limit 1 with the default region: infeasible, then the
    minimised-gamma relaxation under the same constraints is verified."""
    o = lmi.PRESETS["findings"].replace(gamma=0.9)
    r = lmi.design_observer(None, o, relax=True)
    assert r.status == "infeasible"
    assert r.relaxations and r.relaxation is not None and r.relaxation.verified
    assert r.relaxation.gamma == pytest.approx(1.0, abs=0.01)
    s = r.summary()
    assert s["status"] == "infeasible" and s["relaxations"][0]["status"] == "verified"


# ---- verification -----------------------------------------------------------------------------
def test_verification_rejects_corrupted_gain(shipped: lmi.DesignResult) -> None:
    s = lmi.augmented_system(shipped.P_nom, shipped.options.d_scale)
    args = (s, shipped.options, shipped.dt)
    ok = lmi.verify_gains(*args, shipped.P, shipped.H, shipped.L1, shipped.gamma, shipped.eps)
    assert ok.ok
    H = shipped.H.copy()
    H[12, 0] *= 1.5  # f_hat_a1's gain on the roll measurement
    bad = lmi.verify_gains(*args, shipped.P, H, shipped.L1, shipped.gamma, shipped.eps)
    assert not bad.ok and bad.reasons
    L1 = shipped.L1.copy()
    L1[1, 1] = -L1[1, 1]
    bad = lmi.verify_gains(*args, shipped.P, shipped.H, L1, shipped.gamma, shipped.eps)
    assert not bad.ok and any("LMI" in w or "eig" in w for w in bad.reasons)
    P = shipped.P.copy()
    P[0, 0] = -1.0
    bad = lmi.verify_gains(*args, P, shipped.H, shipped.L1, shipped.gamma, shipped.eps)
    assert not bad.ok
    Hn = shipped.H.copy()
    Hn[3, 3] = np.nan
    assert not lmi.verify_gains(*args, shipped.P, Hn, shipped.L1, shipped.gamma, shipped.eps).ok


# ---- cache ------------------------------------------------------------------------------------
def test_shipped_default_loads_fast_without_solving(no_solver: None) -> None:
    t = time.perf_counter()
    r = design_cache.load_design(Airframe(), lmi.DEFAULT_OPTIONS, lmi.DEFAULT_DT)
    dt = time.perf_counter() - t
    assert r.source == "shipped" and r.verified
    assert dt < 0.5


def test_user_cache_used_when_valid(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, shipped: lmi.DesignResult
) -> None:
    o = lmi.DEFAULT_OPTIONS
    key = lmi.model_hash(Airframe().pack(), lmi.DEFAULT_DT, o)
    design_cache.save_design(shipped, design_cache.cache_path(key, tmp_path))

    def boom(*a: object, **k: object) -> None:
        raise _Solved

    monkeypatch.setattr(design_cache, "design_observer", boom)
    r = design_cache.load_design(None, o, lmi.DEFAULT_DT, directory=tmp_path, use_shipped=False)
    assert r.source == "cache" and r.verified
    monkeypatch.setenv("QUADFTC_CACHE_DIR", str(tmp_path / "root"))
    assert cache_root() == tmp_path / "root"
    assert design_cache.cache_path(key).parent == tmp_path / "root" / "nuio"
    design_cache.save_design(shipped, design_cache.cache_path(key))
    assert design_cache.load_design(None, o, use_shipped=False).source == "cache"


def test_stale_cache_is_refused(tmp_path: Path, no_solver: None, shipped: lmi.DesignResult) -> None:
    """A different nominal airframe changes the model hash: neither the shipped file nor a file
    with the old design under the new key may be used."""
    heavier = dataclasses.replace(Airframe(), m=0.45)
    key = lmi.model_hash(heavier.pack(), lmi.DEFAULT_DT, lmi.DEFAULT_OPTIONS)
    assert key != shipped.model_hash
    shutil.copy(design_cache.shipped_design_path(), design_cache.cache_path(key, tmp_path))
    with pytest.raises(design_cache.CacheError, match="stale"):
        design_cache.read_design_file(design_cache.cache_path(key, tmp_path), key)
    with pytest.warns(RuntimeWarning), pytest.raises(_Solved):
        design_cache.load_design(heavier, lmi.DEFAULT_OPTIONS, directory=tmp_path)
    # another dt is another model, too
    with pytest.raises(_Solved):
        design_cache.load_design(None, lmi.DEFAULT_OPTIONS, 2e-3, directory=tmp_path)


def _flip(path: Path, where: float) -> None:
    b = bytearray(path.read_bytes())
    i = int(len(b) * where)
    b[i] ^= 0x5A
    path.write_bytes(bytes(b))


@pytest.mark.parametrize("where", [0.3, 0.6, 0.9])
def test_corrupted_cache_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, no_solver: None, where: float
) -> None:
    key = lmi.model_hash(Airframe().pack(), lmi.DEFAULT_DT, lmi.DEFAULT_OPTIONS)
    bad = tmp_path / "shipped.npz"
    shutil.copy(design_cache.shipped_design_path(), bad)
    _flip(bad, where)
    with pytest.raises(design_cache.CacheError):
        design_cache.read_design_file(bad, key)
    shutil.copy(bad, design_cache.cache_path(key, tmp_path))
    monkeypatch.setattr(design_cache, "_SHIPPED", bad)
    with pytest.warns(RuntimeWarning), pytest.raises(_Solved):
        design_cache.load_design(None, lmi.DEFAULT_OPTIONS, directory=tmp_path)


def test_a_file_is_verified_once_per_process_until_its_bytes_change(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every simulation loads the observer's design: the same bytes are verified once, each
    caller gets its own copy, and a file rewritten (here corrupted in place) is verified anew."""
    path = tmp_path / "design.npz"
    shutil.copy(design_cache.shipped_design_path(), path)
    first = design_cache.read_design_file(path)
    checked = []
    monkeypatch.setattr(design_cache, "verify_design", lambda r: checked.append(r) or boom())

    def boom() -> None:
        raise AssertionError("verified again")

    again = design_cache.read_design_file(path)
    assert not checked and again is not first and again.H is not first.H
    np.testing.assert_array_equal(again.H, first.H)
    again.H[0, 0] += 1.0  # the next caller's copy is not this one
    assert design_cache.read_design_file(path).H[0, 0] == first.H[0, 0]
    monkeypatch.undo()
    _flip(path, 0.6)
    with pytest.raises(design_cache.CacheError):
        design_cache.read_design_file(path)


def test_save_refuses_unverified(shipped: lmi.DesignResult, tmp_path: Path) -> None:
    r = dataclasses.replace(shipped, status="refused")
    with pytest.raises(lmi.DesignError):
        design_cache.save_design(r, tmp_path / "x.npz")


# ---- CLI --------------------------------------------------------------------------------------
def test_cli_paper_reports_infeasible(capsys: pytest.CaptureFixture[str]) -> None:
    import argparse
    import json

    p = argparse.ArgumentParser()
    observer_design.configure_parser(p)
    args = p.parse_args(["--paper", "--no-relax", "--json"])
    assert observer_design.run_design_command(args) == observer_design.EXIT_OK
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "infeasible" and out["gamma_asked"] == 0.5
    assert out["ranks"]["obsv_rank_Abar_Cbar"] == 22
    args = p.parse_args(["--d-scale", "1,2"])
    assert observer_design.run_design_command(args) == observer_design.EXIT_USAGE


def test_write_shipped_regenerates_an_equal_default_design(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """docs/observer.md's maintainer command, written into a copy instead of the package."""
    copy = tmp_path / "default_design.npz"
    monkeypatch.setattr(design_cache, "_SHIPPED", copy)
    assert cli_main(["observer", "design", "--write-shipped"]) == observer_design.EXIT_OK
    assert str(copy) in capsys.readouterr().out
    fresh = design_cache.read_design_file(copy)
    shipped = design_cache.read_design_file(REPO / "firmware_sim" / "data" / "default_design.npz")
    assert fresh.model_hash == shipped.model_hash and fresh.verified
    # a fresh solve agrees within the solver's accuracy, not bit for bit
    assert abs(fresh.gamma - shipped.gamma) <= 1e-4 * shipped.gamma
