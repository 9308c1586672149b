"""configs/large.toml: it loads, has the size it claims, and its energy budget is what makes (P) feasible there
(the default budget provably has no feasible plan at N = 20, M = 10, T = 600; the file says why)."""

from pathlib import Path

from scipy.optimize import minimize_scalar

from ocp import Scenario, load_scenario, model

LARGE = Path(__file__).resolve().parent.parent / "configs" / "large.toml"


def _wpt_shortfall(sc: Scenario) -> float:
    """Energy the MUAVs need by WPT at least, minus what the CUAVs can deliver at most, over the horizon, J: both
    tiers flying at the cheapest speed, every CUAV's surplus (initial charge and harvest) sent to the MUAVs."""
    e, T = sc.energy, sc.horizon * sc.tau
    cheapest = minimize_scalar(lambda v: model.propulsion_power(v * v, sc.propulsion),
                               bounds=(0.0, sc.fleet.v_max_muav), method="bounded").fun
    need = sc.n * (T * (cheapest + sc.radio.p_tx) - e.muav_battery_init)
    deliver = sc.m * e.wpt_efficiency * (e.cuav_battery_init + T * (e.harvest_power - cheapest))
    return need - deliver


def test_the_large_preset_is_the_size_it_claims_and_its_energy_is_what_makes_it_feasible():
    sc = load_scenario(LARGE)
    assert (sc.n, sc.m, sc.horizon, sc.runs) == (20, 10, 600, 1)
    default = Scenario().replace(horizon=600, **{"fleet.n_muav": 20, "fleet.n_cuav": 10})
    assert _wpt_shortfall(default) > 4e5                       # 1284 kJ needed, 835 kJ at most: infeasible
    assert _wpt_shortfall(sc) < 0                              # the preset's CUAVs hold enough
    assert sc.energy.cuav_battery_init < sc.energy.cuav_battery_max
    changed = {k for k in ("cuav_battery_init", "cuav_battery_max", "b_trig")
               if getattr(sc.energy, k) != getattr(default.energy, k)}
    assert changed == {"cuav_battery_init", "cuav_battery_max", "b_trig"}
    assert sc.replace(**{f"energy.{k}": getattr(default.energy, k) for k in changed}) == default.replace(
        runs=1, area=sc.area)                                    # nothing else differs from the defaults
