"""Run the benchmark studies: `python -m benchmarks [--quick] [--only NAME ...]`."""

import argparse
import sys
import time

from . import (
    bound_speed,
    bound_tightness,
    bound_verification,
    certified_gap,
    compare_e2e,
    mpc_window,
    ocp_scaling,
    ocp_speed,
    ocp_targets,
    ocp_trust_region,
    paper_checks,
    rhao_mm,
    rhao_scaling,
    rhao_speed,
    socp_backends,
)

STUDIES = {"rhao": rhao_scaling.main, "rhao-mm": rhao_mm.main, "rhao-speed": rhao_speed.main, "mpc": mpc_window.main,
           "socp": socp_backends.main,
           "ocp": ocp_scaling.main, "ocp-tr": ocp_trust_region.main, "ocp-speed": ocp_speed.main,
           "ocp-targets": ocp_targets.main,
           "bracket": certified_gap.main, "bound-speed": bound_speed.main,
           "bound-verify": bound_verification.main,
           "bound-tight": bound_tightness.main, "compare": compare_e2e.main,
           "paper": paper_checks.main}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    p.add_argument("--quick", action="store_true", help="small sizes, under a minute in all")
    p.add_argument("--only", nargs="+", choices=list(STUDIES), help="run only these studies")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    for name in args.only or STUDIES:
        STUDIES[name](args.quick)
    print(f"\nbenchmarks done in {time.perf_counter() - t0:.1f} s; results in benchmarks/results/")
    return 0


sys.exit(main())
