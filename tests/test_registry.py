"""The method registry (`rhao.simulate`): built-in names, ``mpc-W``, ``module:Class`` specs of a researcher's own
`Policy` and the one-line reasons a spec is refused; and the closed loop's bookkeeping of a trace."""

import sys
import textwrap

import numpy as np
import pytest

from ocp import Scenario, draw_realisation
from rhao import POLICIES, Policy, make_policy, method_name, simulate
from rhao.mpc import MPC
from rhao.simulate import METHOD_NAMES, policy_class, replica_offset

SC = Scenario().replace(horizon=3)

MODULE = '''
import numpy as np
from rhao import Decision, Policy


class Hover(Policy):
    """Hold every position with delta = 0.5, no WPT."""
    name = "hover-test"

    def step(self, obs):
        n, m = len(obs.muav), len(obs.cuav)
        return Decision(obs.muav.copy(), np.full(n, 0.5), obs.cuav.copy(), np.zeros((n, m)), np.zeros((n, m)),
                        {"status": "held"})


class Quiet(Policy):
    """Hover without a status in its log."""
    name = "quiet-test"

    def step(self, obs):
        n, m = len(obs.muav), len(obs.cuav)
        return Decision(obs.muav.copy(), np.full(n, 0.5), obs.cuav.copy(), np.zeros((n, m)), np.zeros((n, m)))


class Settled(Hover):
    """Hover, logging the status an SCA that converged logs."""
    name = "settled-test"

    def step(self, obs):
        dec = super().step(obs)
        dec.log["status"] = "optimal"
        return dec


class Nameless(Hover):
    name = Policy.name


class Blank(Hover):
    name = "  "


class Taken(Hover):
    name = "b3-greedy"


class Window(Hover):
    name = "mpc-4"


class Reserved(Hover):
    name = "ocp-mine"


class NotAPolicy:
    name = "x"


def function():
    pass
'''


@pytest.fixture
def module(tmp_path, monkeypatch):
    (tmp_path / "mypolicies_for_test.py").write_text(textwrap.dedent(MODULE))
    (tmp_path / "broken_for_test.py").write_text("raise RuntimeError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "mypolicies_for_test"
    for name in ("mypolicies_for_test", "broken_for_test"):
        sys.modules.pop(name, None)


def test_a_custom_policy_is_found_named_and_run(module):
    cls = policy_class(f"{module}:Hover")
    assert issubclass(cls, Policy) and cls.name == "hover-test"
    assert method_name(f"{module}:Hover") == "hover-test"
    assert f"{module}:Hover" in POLICIES and POLICIES[f"{module}:Hover"] is cls
    pol = make_policy(f"{module}:Hover", SC)
    trace = simulate(SC, draw_realisation(SC, 0, 0), pol)
    assert trace.plan.method == "hover-test"
    np.testing.assert_array_equal(trace.plan.muav[3], SC.muav_initial)
    assert trace.plan.info.status == "held" and trace.plan.info.iterations == 0
    quiet = simulate(SC, draw_realisation(SC, 0, 0), make_policy(f"{module}:Quiet", SC))
    assert quiet.plan.info.status == "ok" and quiet.plan.info.iterations == 0
    settled = simulate(SC, draw_realisation(SC, 0, 0), make_policy(f"{module}:Settled", SC))
    assert settled.plan.info.status == "ok"                     # "optimal" slots are "ok" in the plan


def test_the_observed_batteries_are_the_evaluators():
    """The charges a policy observes at slot t are the evaluator's battery trajectories at t - 1, with CUAVs
    that move (rhao-follow) and WPT (a high trigger)."""
    from ocp.evaluate import battery_trajectories
    from rhao.energy import RHAOFollow

    class Recorder(RHAOFollow):
        def reset(self, rng):
            super().reset(rng)
            self.seen = []

        def step(self, obs):
            self.seen.append((obs.muav_battery.copy(), obs.cuav_battery.copy()))
            return super().step(obs)

    sc = Scenario().replace(horizon=6, **{"energy.b_trig": 11.9e3, "fleet.cuav_ring_radius": 150.0})
    pol = Recorder(sc)
    trace = simulate(sc, draw_realisation(sc, 0, 0), pol)
    bm, bc = battery_trajectories(sc, trace.plan)
    assert np.any(trace.plan.wpt_power > 0) and np.any(np.diff(trace.plan.cuav, axis=0) != 0)
    for t, (m, c) in enumerate(pol.seen, start=1):
        np.testing.assert_allclose(m, bm[t - 1], rtol=1e-12)
        np.testing.assert_allclose(c, bc[t - 1], rtol=1e-12)


@pytest.mark.parametrize(("attr", "why"), [
    ("Nope", "module 'mypolicies_for_test' has no attribute 'Nope'"),
    ("NotAPolicy", "is not a subclass of rhao.Policy"),
    ("function", "is not a subclass of rhao.Policy"),
    ("Nameless", "set the class attribute `name`"),
    ("Blank", "set the class attribute `name`"),
    ("Taken", "its name 'b3-greedy' is taken by a built-in method"),
    ("Window", "its name 'mpc-4' is taken by a built-in method"),
    ("Reserved", "its name 'ocp-mine' is taken by a built-in method"),
])
def test_a_bad_spec_is_refused_with_its_reason(module, attr, why):
    spec = f"{module}:{attr}"
    with pytest.raises(ValueError) as err:
        policy_class(spec)
    assert why in str(err.value) and str(err.value).startswith(f"'{spec}'") and "\n" not in str(err.value)
    with pytest.raises(ValueError, match="choose another|set the class|not a subclass|no attribute"):
        method_name(spec)


def test_modules_that_do_not_import(module):
    with pytest.raises(ValueError, match="cannot import module 'no_such_module_here'"):
        policy_class("no_such_module_here:Thing")
    with pytest.raises(ValueError, match=r"importing 'broken_for_test' raised RuntimeError: boom"):
        policy_class("broken_for_test:Thing")


def test_builtin_names_windows_and_unknown_names():
    assert set(POLICIES) == {"rhao", "rhao-ls", "rhao-prox", "rhao-prox-bound", "rhao-early", "rhao-crit",
                             "rhao-follow", "rhao-energy", "b1-static", "b2-fixed-delta", "b2-deflect",
                             "b3-greedy", "b4-random"}
    assert METHOD_NAMES == ", ".join(POLICIES) + ", mpc-<W>, module:Class"
    for name in POLICIES:
        assert method_name(name) == name and make_policy(name, SC).name == name
    assert method_name("mpc-12") == "mpc-12"
    pol = POLICIES["mpc-3"](SC)
    assert isinstance(pol, MPC) and pol.window == 3
    for bad in ("mpc-0", "mpc-", "rhao2", "", "mpc-03"):
        assert bad not in POLICIES
        with pytest.raises(ValueError, match=f"unknown method '{bad}'"):
            method_name(bad)
        with pytest.raises(ValueError, match="allowed rhao, rhao-ls"):
            make_policy(bad, SC)
    assert 3 not in POLICIES and None not in POLICIES
    with pytest.raises(KeyError):
        POLICIES[3]


def test_a_former_name_runs_the_method_under_its_new_name():
    """rhao-mm, rhao-ls's name before it was renamed, is accepted for one release: it builds rhao-ls and its rows
    carry the new name; it is not listed, and no plug-in may take it."""
    assert "rhao-mm" in POLICIES and "rhao-mm" not in METHOD_NAMES.split(", ")
    assert POLICIES["rhao-mm"] is POLICIES["rhao-ls"]
    assert method_name("rhao-mm") == "rhao-ls" and make_policy("rhao-mm", SC).name == "rhao-ls"


def test_the_trace_records_the_estimator_and_the_slots():
    sc = SC.replace(horizon=4)
    r = draw_realisation(sc, 2, 1)
    trace = simulate(sc, r, "rhao")
    np.testing.assert_array_equal(trace.estimates[0], r.initial_estimate(replica_offset()))
    assert np.isnan(trace.ranges[0]).all() and np.isfinite(trace.ranges[1:]).all()
    assert trace.estimates.shape == (5, 6) and trace.covariances.shape == (5, 6, 6) and trace.ranges.shape == (5, 3)
    slots = trace.plan.info.slots
    assert [s["slot"] for s in slots] == [1, 2, 3, 4] and all(s["step_time"] > 0 for s in slots)
    assert trace.plan.info.iterations == sum(s["sca_iterations"] for s in slots)
    assert trace.plan.info.wall_time == pytest.approx(sum(s["step_time"] for s in slots), rel=1e-12)
    statuses = {s["status"] for s in slots} - {"optimal", "ok"}
    assert trace.plan.info.status == (",".join(sorted(statuses)) or "ok")
    assert len(simulate(sc, r, "rhao", horizon=2).plan.info.slots) == 2
    with pytest.raises(ValueError, match="realisation covers 4 slots, 5 requested"):
        simulate(sc, r, "rhao", horizon=5)


def test_a_muav_senses_until_its_charge_goes_below_zero():
    """energy.depleted = "stop", B1 hovering from 0.5 J above one slot's hover energy: after slot 1 the MUAVs
    hold 0.5 J and still sense; after slot 2 they are below zero and take no range from then on, and the EKF
    (predicting only) stays finite."""
    hover = (SC.propulsion.p0 + SC.propulsion.p1 + SC.radio.p_tx) * SC.tau
    sc = SC.replace(horizon=3, **{"energy.depleted": "stop", "energy.muav_battery_init": hover + 0.5})
    trace = simulate(sc, draw_realisation(sc, 0, 0), "b1-static")
    assert np.isfinite(trace.ranges[1]).all()
    assert np.isnan(trace.ranges[2:]).all()
    assert np.isfinite(trace.estimates).all() and np.isfinite(trace.covariances).all()
    # without measurements the covariance only grows
    assert np.trace(trace.covariances[3]) > np.trace(trace.covariances[2]) > np.trace(trace.covariances[1])
