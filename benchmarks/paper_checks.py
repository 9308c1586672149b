"""Study 6, the paper's Section IV recomputed: `python -m benchmarks --only paper [--quick]`.

Every number docs/paper.md quotes comes from here (seed 0, runs 0..9, T = 60, closed-loop methods only, as
`compare --ocp none` runs them; the methods' own plans scored by the one evaluator).  Four CSVs:

* ``paper_configs.csv``: mean rho of each method under each configuration (the paper's scenario as
  configs/paper.toml reads it, the tool's default, a diffuse prior, each with ``energy.depleted = "stop"``),
  with the feasible and dry runs;
* ``paper_slots.csv``: RHAO's mean rho per slot under the default and the paper's configuration;
* ``paper_sca.csv``: Block 2's behaviour per method (SOCPs per slot, share at the cap, share of slots whose
  rho_t never rose over the SCA iterations, share whose returned rho_t is above rho_t at q[t-1]) and the gap
  to the per-run reference and lower bound of the committed default comparison (results/compare/runs.csv,
  the same realisations; empty unless RHAO reproduces its committed mean rho);
* ``paper_checks.csv``: one row per consistency argument (``check``, ``quantity``, ``value``, ``paper``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from compare.report import PAPER
from ocp import Scenario, draw_realisation, evaluate, load_scenario, model
from ocp.evaluate import battery_trajectories
from rhao import make_policy, run

from .common import show, write

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("rhao", "rhao-mm", "rhao-prox", "b1-static", "b2-fixed-delta", "b2-deflect", "b3-greedy", "b4-random")
ENERGY = ("rhao", "rhao-early", "rhao-crit", "rhao-follow", "rhao-energy")
SCA = ("rhao", "rhao-mm", "rhao-prox", "rhao-prox-bound")
LATE = 50                                     # "a late-episode rise as battery constraints bite around slot 50"


def configurations() -> dict[str, Scenario]:
    paper = load_scenario(ROOT / "configs" / "paper.toml")
    default = Scenario()
    diffuse = {"target.prior_position_std": 100.0, "target.prior_velocity_std": 10.0}
    stop = {"energy.depleted": "stop"}
    return {"paper.toml": paper, "default": default, "diffuse prior": default.replace(**diffuse),
            "paper.toml, depleted stop": paper.replace(**stop), "default, depleted stop": default.replace(**stop)}


def closed_loop(sc: Scenario, methods, runs: int) -> dict[str, list[tuple]]:
    """(plan, metrics, realisation) per run for each method, seed 0."""
    out = {}
    for name in methods:
        policy = make_policy(name, sc)
        rows = []
        for r in range(runs):
            real = draw_realisation(sc, 0, r)
            plan = run(sc, real, policy)
            rows.append((plan, evaluate(plan, real.target_positions, sc), real))
        out[name] = rows
    return out


def _dry(sc: Scenario, plan) -> bool:
    return bool((battery_trajectories(sc, plan)[0] < 0).any())


def _c7a(m) -> bool:
    return bool(np.nanmax(m.residuals["C7a"][1:]) > m.tol)


def config_table(loops: dict[str, dict], scenarios: dict[str, Scenario]) -> pd.DataFrame:
    rows = [{"config": "paper (Sec. IV-C)", "method": k, "mean_rho": v[0]} for k, v in PAPER.items()]
    for cfg, by_method in loops.items():
        sc = scenarios[cfg]
        for name, res in by_method.items():
            rows.append({"config": cfg, "method": name, "mean_rho": float(np.mean([m.mean_rho for _, m, _ in res])),
                         "feasible_runs": sum(m.feasible for _, m, _ in res),
                         "dry_runs": sum(_dry(sc, p) for p, _, _ in res),
                         "c7a_runs": sum(_c7a(m) for _, m, _ in res), "runs": len(res)})
    return pd.DataFrame(rows)


def committed_references(rhao: list) -> dict[int, tuple[float, float]]:
    """Per run: (reference, lower bound) of the committed default comparison (results/compare/runs.csv, seed 0,
    the same realisations), used only if RHAO reproduces its committed mean rho there to 1e-9."""
    runs = pd.read_csv(ROOT / "results" / "compare" / "runs.csv")
    runs = runs[runs["replica"] == 0]                  # the unperturbed trajectories, which closed_loop flies
    out = {}
    for r, (_, m, _) in enumerate(rhao):
        g = runs[runs["run"] == r].set_index("method")
        if "rhao" not in g.index or abs(g.loc["rhao", "mean_rho"] / m.mean_rho - 1) > 1e-9:
            return {}
        ref = g.loc["rhao", "reference"]
        out[r] = (float(g.loc[ref, "mean_rho"]) if isinstance(ref, str) and ref else np.nan,
                  float(g.loc["rhao", "lower_bound"]))
    return out


def sca_table(by_method: dict[str, list], refs: dict[int, tuple[float, float]]) -> pd.DataFrame:
    rows = []
    for name, res in by_method.items():
        logs = [s for p, _, _ in res for s in p.info.slots]
        its = np.array([s["sca_iterations"] for s in logs])
        start = np.array([s["rho_path"][0] for s in logs])
        end = np.array([s.get("rho_returned", s["rho_path"][-1]) for s in logs])
        cap = make_policy(name, Scenario()).settings.max_iter
        rows.append({"method": name, "socp_per_slot": its.mean(), "at_cap": float(np.mean(its >= cap)),
                     "monotone": float(np.mean([s["monotone"] for s in logs])),
                     "returned_above_start": float(np.mean(end > start * (1 + 1e-12))),
                     "mean_rho": float(np.mean([m.mean_rho for _, m, _ in res])),
                     "feasible_runs": sum(m.feasible for _, m, _ in res), "runs": len(res)})
        gaps = np.array([m.mean_rho / refs[r][0] - 1 if r in refs else np.nan for r, (_, m, _) in enumerate(res)])
        to_bound = np.array([m.mean_rho / refs[r][1] - 1 if r in refs else np.nan for r, (_, m, _) in enumerate(res)])
        rows[-1].update(gap_mean=np.mean(gaps), gap_min=np.min(gaps), gap_max=np.max(gaps),
                        gap_to_bound_mean=np.mean(to_bound))
    return pd.DataFrame(rows)


def per_slot(res: list) -> np.ndarray:
    """Mean over runs of rho_t, t = 0..T."""
    return np.mean([m.rho for _, m, _ in res], axis=0)


def sensing_off(sc: Scenario, res: list, first: int) -> float:
    """Mean rho of the given plans with every MUAV's delta set to 0 from slot `first` on (no measurement)."""
    out = []
    for plan, _, real in res:
        p = dataclasses.replace(plan, delta=plan.delta.copy())
        p.delta[first:] = 0.0
        out.append(evaluate(p, real.target_positions, sc).mean_rho)
    return float(np.mean(out))


def bound_slack(sc: Scenario, plan, real, slots, samples: int = 300) -> list[tuple[int, float]]:
    """At the given slots of a closed-loop plan: L (`rhao.prox.lipschitz_bound`) over the largest second
    derivative of rho_t (delta fixed) along random horizontal directions at random points of the speed balls
    (central differences, h = 0.05 m).  The EKF is re-run to recover each slot's prediction."""
    from rhao.blocks import delta_star
    from rhao.ekf import RangeEKF
    from rhao.prox import lipschitz_bound

    F, Q, J0 = model.dynamics(sc)
    ekf = RangeEKF(real.initial_estimate(), np.linalg.inv(J0))
    rng = np.random.default_rng(0)
    reach = sc.fleet.v_max_muav * sc.tau
    out = []
    for t in range(1, max(slots) + 1):
        ekf.predict(F, Q)
        if t in slots:
            jp, xi, start = ekf.information, ekf.mean[:3], plan.muav[t - 1]
            d = delta_star(start, sc)

            def rho(q, jp=jp, xi=xi, d=d):
                return np.trace(np.linalg.inv(jp + model.measurement_fim(list(q), xi, list(d), sc.radio)))
            worst = 0.0
            for _ in range(samples):
                q = start.copy()
                ang, rad = rng.uniform(0, 2 * np.pi, sc.n), reach * np.sqrt(rng.uniform(0, 0.99, sc.n))
                q[:, 0] += rad * np.cos(ang)
                q[:, 1] += rad * np.sin(ang)
                u = np.zeros_like(q)
                u[:, :2] = rng.standard_normal((sc.n, 2))
                u /= np.linalg.norm(u)
                worst = max(worst, (rho(q + 0.05 * u) - 2 * rho(q) + rho(q - 0.05 * u)) / 0.05 ** 2)
            out.append((t, lipschitz_bound(jp, xi, start, d, sc) / worst))
        ranges = np.full(sc.n, np.nan)                      # replay the plan's measurements (as rhao.simulate)
        dist = np.linalg.norm(plan.muav[t] - real.target[t, :3], axis=1)
        sensed = plan.delta[t] > 0
        ranges[sensed] = dist[sensed] + np.sqrt(model.range_variance(
            dist[sensed] ** 2, np.minimum(plan.delta[t, sensed], 1.0), sc.radio)) * real.range_noise[t, sensed]
        ekf.update(ranges, plan.muav[t], plan.delta[t], sc.radio)
    return out


def checks(loops: dict[str, dict], scenarios: dict[str, Scenario], energy: dict[str, list]) -> pd.DataFrame:
    rows = []

    def add(check, quantity, value, paper=np.nan):
        rows.append({"check": check, "quantity": quantity, "value": float(value), "paper": paper})

    # 1. RHAO's per-slot profile cannot average 74.5
    for cfg in ("default", "paper.toml"):
        res = loops[cfg]["rhao"]
        rho = per_slot(res)
        T = len(rho) - 1
        add("rhao profile", f"{cfg}: rho_1 [m^2]", rho[1], 80.0)
        add("rhao profile", f"{cfg}: rho_5 [m^2]", rho[5], 1.0)
        add("rhao profile", f"{cfg}: largest rho_t, slots 5..{T} [m^2]", rho[5:].max())
        add("rhao profile", f"{cfg}: mean rho [m^2]", rho[1:].mean(), PAPER["rhao"][0])
        need = (PAPER["rhao"][0] * T - rho[1:LATE].sum()) / (T - LATE + 1)
        add("rhao profile", f"{cfg}: mean rho_t over slots {LATE}..{T} that a mean of 74.5 needs [m^2]", need)
        add("rhao profile", f"{cfg}: mean rho with all sensing off from slot {LATE} [m^2]",
            sensing_off(scenarios[cfg], res, LATE))
    # 2. WPT cannot keep every MUAV above B_trig for 60 s
    sc = scenarios["default"]
    v = np.linspace(0, sc.fleet.v_max_muav, 25001)
    power = model.propulsion_power(v ** 2, sc.propulsion) + sc.radio.p_tx
    k = int(np.argmin(power))
    e = sc.energy
    add("energy", "minimum-power speed [m/s]", v[k])
    add("energy", "MUAV power at it, propulsion + P_tx [W]", power[k])
    add("energy", "MUAV power at v_max, propulsion + P_tx [W]", power[-1])
    add("energy", "MUAV power hovering, propulsion + P_tx [W]", power[0])
    add("energy", "slots from B_init to B_trig at the minimum power [s]", (e.muav_battery_init - e.b_trig) / power[k])
    for name, res in loops["default"].items():
        below = [float(np.mean(np.min(battery_trajectories(sc, p)[0], axis=0) < e.b_trig)) for p, _, _ in res]
        add("energy", f"{name}: share of MUAVs that cross below B_trig", np.mean(below), 0.0)
    # 3. delta = 0.5 against delta*
    qs = np.concatenate([p.muav[1:].reshape(-1, 3) for p, _, _ in loops["default"]["rhao"]])
    ds = np.array([model.delta_opt(q, sc.radio) for q in qs])
    add("time split", "delta* over RHAO's positions: smallest", ds.min())
    add("time split", "delta* over RHAO's positions: largest", ds.max())
    add("time split", "FIM given up by delta = 0.5, 1 - 0.5 / delta*: smallest", 1 - 0.5 / ds.min(), 0.40)
    add("time split", "FIM given up by delta = 0.5, 1 - 0.5 / delta*: largest", 1 - 0.5 / ds.max(), 0.40)
    xs = np.linspace(0, 1000, 41)
    area = np.array([model.delta_opt(np.array([x, y, sc.fleet.altitude]), sc.radio) for x in xs for y in xs])
    add("time split", "delta* over the 1 km x 1 km area at H: smallest", area.min())
    # 4. B2 against B3
    for cfg in ("default", "paper.toml"):
        rho = {n: np.mean([m.mean_rho for _, m, _ in loops[cfg][n]]) for n in ("b2-fixed-delta", "b2-deflect",
                                                                                  "b3-greedy")}
        add("b2 vs b3", f"{cfg}: b2-fixed-delta / b3-greedy", rho["b2-fixed-delta"] / rho["b3-greedy"],
            PAPER["b2-fixed-delta"][0] / PAPER["b3-greedy"][0])
        add("b2 vs b3", f"{cfg}: b2-deflect / b3-greedy", rho["b2-deflect"] / rho["b3-greedy"],
            PAPER["b2-fixed-delta"][0] / PAPER["b3-greedy"][0])
        for n in ("b2-fixed-delta", "b2-deflect", "b3-greedy"):
            add("b2 vs b3", f"{cfg}: {n} runs breaking C7a", sum(_c7a(m) for _, m, _ in loops[cfg][n]))
    # 4b. the slack of rhao-prox's Lipschitz bound: L against the largest sampled curvature in the speed balls
    plan, _, real = loops["default"]["rhao-prox"][0]
    for t, slack in bound_slack(sc, plan, real, (1, 5, 20, 40, 59)):
        add("convergence", f"run 0, slot {t}: Lipschitz bound / largest sampled curvature", slack)
    # 5. why RHAO runs dry, and what the energy-aware variants change
    res = loops["default"]["rhao"]
    speeds = np.concatenate([np.linalg.norm(np.diff(p.muav, axis=0), axis=-1).ravel() / sc.tau for p, _, _ in res])
    add("dry runs", "rhao: mean MUAV speed [m/s]", speeds.mean())
    add("dry runs", "rhao: share of MUAV steps at >= 99 % of v_max", np.mean(speeds >= 0.99 * sc.fleet.v_max_muav))
    stop = scenarios["default, depleted stop"]
    for name, r in energy.items():
        add("dry runs", f"{name}: dry runs (default)", sum(_dry(sc, p) for p, _, _ in r))
        add("dry runs", f"{name}: lowest MUAV charge [kJ]", min(m.min_muav_battery for _, m, _ in r) / 1e3)
        add("dry runs", f"{name}: mean rho with depleted = stop [m^2]",
            np.mean([evaluate(p, real.target_positions, stop).mean_rho for p, _, real in r]))
    return pd.DataFrame(rows)


def main(quick: bool) -> pd.DataFrame:
    runs = 2 if quick else 10
    scenarios = configurations()
    loops = {cfg: closed_loop(sc, METHODS, runs) for cfg, sc in scenarios.items()}
    energy = closed_loop(scenarios["default"], ENERGY, runs)
    bound_only = closed_loop(scenarios["default"], ("rhao-prox-bound",), runs)
    sca = sca_table({**{n: loops["default"][n] for n in SCA if n in loops["default"]}, **bound_only},
                    committed_references(loops["default"]["rhao"]))
    configs = config_table(loops, scenarios)
    slots = pd.DataFrame({"slot": np.arange(scenarios["default"].horizon + 1),
                          **{f"rhao {cfg}": per_slot(loops[cfg]["rhao"]) for cfg in ("default", "paper.toml")}})
    table = checks(loops, scenarios, energy)
    write("paper_configs", configs)
    write("paper_slots", slots)
    write("paper_sca", sca)
    write("paper_checks", table)
    wide = configs.pivot_table(index="method", columns="config", values="mean_rho", sort=False)
    show("The paper's Section IV: mean rho [m^2] per method and configuration (seed 0)", wide.reset_index())
    show("Block 2 per method, default scenario", sca)
    show("The consistency checks of docs/paper.md", table)
    return table
