"""The disk cache of built NLPs (`ocp.solver_cache`): a cached solver solves bit for bit like a fresh
build, the key separates every NLP that differs, a corrupt entry is rebuilt, and ``--no-cache`` writes
nothing."""

import dataclasses

import numpy as np
import pytest

from compare.cli import main
from ocp import Scenario, draw_realisation, solver_cache
from ocp.reference import build_ocp, pursuit_plan
from ocp.transcription import OCPOptions, WholeHorizonOCP

T = 6


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return tmp_path / "xdg" / "rhao-bench" / "nlp"


def _entries(folder):
    return sorted(p.name for p in folder.glob("nlp-*.npz")) if folder.is_dir() else []


def _solve(sc, mode, options=None, seed_run=0):
    """(built OCP, solution) from the pursuit plan on realisation `seed_run`; fixed mode without WPT, relaxed from
    that plan."""
    real = draw_realisation(sc, 0, seed_run)
    ocp = WholeHorizonOCP(sc, T, mode, options)
    start = pursuit_plan(sc, real.target_positions, T)
    zero = np.zeros((T + 1, sc.n, sc.m))
    return ocp, ocp.solve(start, real.target_positions, admission=zero if mode == "fixed" else None)


def _same(a, b):
    """Two solutions are bit for bit equal: every plan array, the status and the iteration count."""
    for field in ("muav", "cuav", "delta", "admission", "wpt_power"):
        assert np.array_equal(getattr(a.plan, field), getattr(b.plan, field), equal_nan=True), field
    assert (a.plan.info.status, a.plan.info.iterations) == (b.plan.info.status, b.plan.info.iterations)
    assert a.objective == b.objective and a.metrics.mean_rho == b.metrics.mean_rho


@pytest.mark.parametrize("mode", ["fixed", "relaxed"])
def test_a_cached_solver_solves_bit_for_bit_like_a_fresh_build(cache, mode):
    sc = Scenario()
    fresh, fresh_sol = _solve(sc, mode, OCPOptions(cache=False))
    assert not fresh.cache_hit and _entries(cache) == []          # cache=False writes nothing
    first, first_sol = _solve(sc, mode)
    assert not first.cache_hit and len(_entries(cache)) == 1
    second, second_sol = _solve(sc, mode)
    assert second.cache_hit
    for sol in (first_sol, second_sol):
        _same(fresh_sol, sol)
    assert second_sol.plan.info.status.startswith("Solve_Succeeded")
    np.testing.assert_array_equal(second.kinds, fresh.kinds)
    np.testing.assert_array_equal(second._ubg, fresh._ubg)


def test_the_key_separates_every_nlp_that_differs():
    sc, o = Scenario(), OCPOptions()
    base = solver_cache.key_material(sc, T, "fixed", o)
    differing = [
        solver_cache.key_material(sc, T + 1, "fixed", o),
        solver_cache.key_material(sc, T, "relaxed", o),
        solver_cache.key_material(sc.replace(**{"fleet.n_muav": 4}), T, "fixed", o),    # structure
        solver_cache.key_material(sc.replace(**{"radio.kappa_s": 6e-9}), T, "fixed", o),  # a folded-in constant
        solver_cache.key_material(sc.replace(**{"target.sigma_q": 0.6}), T, "fixed", o),
        solver_cache.key_material(sc.replace(**{"energy.d_wpt": 51.0}), T, "fixed", o),
        solver_cache.key_material(sc, T, "fixed", dataclasses.replace(o, hover_eps=1e-7)),
        solver_cache.key_material(sc, T, "fixed", dataclasses.replace(o, c5b_relaxation=1e-5)),
        solver_cache.key_material(sc, T, "fixed", dataclasses.replace(o, parametric_initial=True)),
        solver_cache.key_material(sc, T, "fixed", dataclasses.replace(o, hessian="limited-memory")),
    ]
    assert len({solver_cache.entry_path(m) for m in [base, *differing]}) == len(differing) + 1
    # what only Ipopt or the solve loop reads, or what no NLP reads, shares the entry
    for same in (solver_cache.key_material(sc, T, "fixed", dataclasses.replace(o, max_iter=7, max_wall_time=3.0,
                                                                                trust_radius=None, print_level=5)),
                 solver_cache.key_material(sc.replace(runs=3), T, "fixed", o)):
        assert same == base


def test_scenarios_that_differ_in_one_number_never_share_a_solver(cache):
    sc1 = Scenario()
    sc2 = sc1.replace(**{"radio.kappa_s": 2 * sc1.radio.kappa_s})      # folded into the NLP as a constant
    _solve(sc1, "fixed")
    other, cached_sol = _solve(sc2, "fixed")
    assert not other.cache_hit and len(_entries(cache)) == 2
    again, again_sol = _solve(sc2, "fixed")
    assert again.cache_hit
    _, fresh_sol = _solve(sc2, "fixed", OCPOptions(cache=False))
    _same(fresh_sol, cached_sol)
    _same(fresh_sol, again_sol)
    _, sc1_sol = _solve(sc1, "fixed", OCPOptions(cache=False))
    assert sc1_sol.metrics.mean_rho != fresh_sol.metrics.mean_rho


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_a_corrupt_entry_is_rebuilt(cache, damage):
    sc = Scenario()
    _, good = _solve(sc, "fixed")
    (entry,) = cache.glob("nlp-*.npz")
    data = entry.read_bytes()
    entry.write_bytes({"garbage": b"not an npz" * 100, "truncated": data[: len(data) // 2], "empty": b""}[damage])
    rebuilt, sol = _solve(sc, "fixed")
    assert not rebuilt.cache_hit
    _same(good, sol)
    hit, sol = _solve(sc, "fixed")                   # the rebuilt entry replaced the damaged one
    assert hit.cache_hit
    _same(good, sol)


def test_an_unwritable_cache_folder_is_skipped(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder would go")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    ocp, sol = _solve(Scenario(), "fixed")
    assert not ocp.cache_hit and sol.plan.info.status.startswith("Solve_Succeeded")


def test_the_cache_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert solver_cache.cache_dir() == tmp_path / "rhao-bench" / "nlp"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")             # not absolute: ignored, as the spec says
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert solver_cache.cache_dir() == tmp_path / "home" / ".cache" / "rhao-bench" / "nlp"


def test_clear_removes_only_cache_files(cache):
    _solve(Scenario(), "fixed")
    mine = cache / "notes.txt"
    mine.write_text("not ours")
    assert solver_cache.clear() == 1
    assert _entries(cache) == [] and mine.exists()


def test_eviction_keeps_the_folder_under_its_limit(cache, monkeypatch):
    sc = Scenario()
    _solve(sc, "fixed")
    (first,) = cache.glob("nlp-*.npz")
    monkeypatch.setattr(solver_cache, "MAX_BYTES", first.stat().st_size + 1)
    _solve(sc.replace(**{"radio.kappa_s": 6e-9}), "fixed")
    assert len(_entries(cache)) == 1 and not first.exists()        # the older entry made room


@pytest.mark.parametrize("flag, writes", [("--no-cache", False), ("--cache", True)])
def test_no_cache_writes_nothing(cache, tmp_path, flag, writes):
    argv = ["--horizon", "3", "--runs", "1", "--methods", "rhao", "--ocp", "fixed", "--ocp-starts", "0", "--no-bound",
            "--quiet", flag, "--out", str(tmp_path / "out")]
    build_ocp.cache_clear()                          # this process may hold the NLP from another test
    assert main(argv) == 0
    assert bool(_entries(cache)) is writes
    if not writes:
        assert not cache.exists()
