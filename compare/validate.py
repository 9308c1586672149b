"""Checks of command-line input that must pass before any work starts (docs/scenario.md).

`compare` and `compare sweep` call these on their arguments right after parsing, so that a bad output
folder, an integer a solver cannot hold, a malformed scheduler address or an unexpectedly huge run is a
one-line error (exit status 2) while nothing has been computed or written yet.  Each check raises
`compare.errors.UsageError` (the one such class, also importable from here); none touches the filesystem
beyond reading it.  Whether an existing folder is ours to replace is `compare.outputs.check_output_folder`'s
to say, which `output_folder` calls last.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from .errors import UsageError
from .outputs import check_output_folder

if TYPE_CHECKING:
    from ocp import Scenario

INT_MAX = 2 ** 31 - 1          # Ipopt's Index is a C int: a larger max_iter wraps around inside Ipopt
TOML_INT_MAX = 2 ** 63 - 1     # TOML integers are signed 64-bit: a larger seed makes scenario.toml unreadable
MAX_JOBS = 1024                # local worker processes; a typo such as 10**9 would fork without end
# Room the output folder's name needs for its siblings: DIR.partial/, .DIR.tmp-XXXXXXXX, .DIR.old-XXXXXXXX
SIBLING_ROOM = 16
# Work above which a line with its size is printed, and above which --yes is required.  The size is
# sum over tasks of (N + M) T, agent-slots: the default comparison (10 runs, T = 60, N = 3, M = 2) is 3,000
# and takes about 5 minutes on one core with the OCP and the bound; the cost grows faster than linearly in T.
WORK_NOTICE = 20_000
WORK_CONFIRM = 1_000_000
SCHEDULER_PROTOCOLS = ("tcp", "tls", "inproc", "ucx", "ws", "wss")

__all__ = ["UsageError", "confirm_work", "grid_work", "integer_option", "output_folder", "scenario_work",
           "scheduler_address", "work_size"]


def integer_option(flag: str, value: int, lo: int, hi: int, why: str = "") -> None:
    """`value` is an integer with `lo <= value <= hi`, else a UsageError naming the flag, the allowed range and
    why the limit exists."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        reason = f" ({why})" if why else ""
        raise UsageError(f"{flag} = {value}: allowed an integer from {lo} to {hi}{reason}")


def _limit(path: Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(path, name))
    except (OSError, ValueError):
        return default


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:                       # e.g. a name too long for the filesystem: reported below
        return False


def output_folder(path: Path, flag: str) -> Path:
    """The resolved output folder named by `flag`, checked before any work: it has a name (not the root), the
    name leaves room for its siblings on the filesystem, its nearest existing ancestor is a writable folder,
    and then (`compare.outputs.check_output_folder`) it is not a file, does not contain the current folder (it
    is replaced as a whole) and, if it exists, is empty or an output folder of ours."""
    try:
        out = path.resolve()
    except (OSError, RuntimeError) as exc:
        raise UsageError(f"{flag} {path}: cannot be resolved ({exc})") from None
    if out == out.parent or not out.name:
        raise UsageError(f"{flag} {path}: is the root folder; allowed a folder with a name")
    ancestor = out.parent
    while not _exists(ancestor) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UsageError(f"{flag} {path}: {ancestor} is a file; allowed a folder inside a folder")
    name_max = _limit(ancestor, "PC_NAME_MAX", 255)
    for part in out.parts[1:]:
        size = len(os.fsencode(part)) + (SIBLING_ROOM if part == out.name else 0)
        if size > name_max:
            raise UsageError(f"{flag}: the name '{part[:40]}...' is {len(os.fsencode(part))} bytes; allowed at most "
                             f"{name_max - SIBLING_ROOM} for the output folder (the filesystem's {name_max}, less "
                             f"room for its .partial and temporary siblings) and {name_max} for its parents")
    path_max = _limit(ancestor, "PC_PATH_MAX", 4096)
    if len(os.fsencode(str(out))) + SIBLING_ROOM + 64 > path_max:
        raise UsageError(f"{flag}: the path is {len(os.fsencode(str(out)))} bytes; allowed well below the "
                         f"filesystem's {path_max}")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: cannot create anything in {ancestor} (permission denied)")
    check_output_folder(path, flag)       # a file or symlink, around the current folder, not ours: refused
    return out


def scheduler_address(address: str) -> None:
    """A Dask scheduler address: ``[PROTOCOL://]HOST[:PORT]`` with a known protocol, a host and a valid port."""
    example = "allowed an address such as tcp://10.0.0.5:8786"
    if not address.strip():
        raise UsageError(f"--scheduler '{address}': empty; {example}")
    if any(c.isspace() for c in address):
        raise UsageError(f"--scheduler '{address}': contains white space; {example}")
    protocol, sep, rest = address.partition("://")
    if not sep:
        protocol, rest = "tcp", address
    if protocol not in SCHEDULER_PROTOCOLS:
        raise UsageError(f"--scheduler '{address}': unknown protocol '{protocol}'; allowed "
                         f"{', '.join(SCHEDULER_PROTOCOLS)} ({example})")
    if protocol == "inproc":
        if not rest:
            raise UsageError(f"--scheduler '{address}': no address after inproc://; {example}")
        return
    try:
        parts = urlsplit(f"{protocol}://{rest}")
        host, _ = parts.hostname, parts.port
    except ValueError as exc:
        raise UsageError(f"--scheduler '{address}': not an address ({exc}); {example}") from None
    if not host or parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise UsageError(f"--scheduler '{address}': not an address (expected HOST[:PORT]); {example}")
    if parts.port is None:                 # Dask has no default port for a client: it would fail after a wait
        raise UsageError(f"--scheduler '{address}': no port (expected HOST:PORT, e.g. 8786); {example}")


@dataclass(frozen=True)
class WorkSize:
    """How much a comparison or sweep computes: its tasks, slots, agents and the OCP's size."""
    tasks: int
    slots: int              # sum over tasks of T
    agent_slots: int        # sum over tasks of (N + M) T: the size compared with WORK_NOTICE / WORK_CONFIRM
    variables: int          # decision variables of the largest whole-horizon NLP (0 without the OCP)
    methods: int

    def text(self) -> str:
        nlp = f"; about {self.variables:,} variables per OCP solve" if self.variables else ""
        return (f"{self.tasks:,} tasks x {self.methods} methods, {self.slots:,} slots, "
                f"{self.agent_slots:,} agent-slots (N + M) T{nlp}")


def work_size(horizons: Sequence[int], n_muavs: Sequence[int], n_cuavs: Sequence[int], others: int, runs: int,
              methods: int, ocp: bool) -> WorkSize:
    """The size of the full grid horizons x n_muavs x n_cuavs x `others` points, `runs` tasks each, of
    `methods` closed-loop methods and the OCP if `ocp`; computed without building any scenario.

    The NLP's count is the relaxed mode's: per slot 2N + 2M positions, N splits, 2NM powers and admissions,
    N + M charges and the 21 entries of the covariance (`ocp.transcription`)."""
    per = others * runs
    nT, nN, nM = len(horizons), len(n_muavs), len(n_cuavs)
    T, N, M = max(horizons), max(n_muavs), max(n_cuavs)
    return WorkSize(tasks=nT * nN * nM * per, slots=sum(horizons) * nN * nM * per,
                    agent_slots=(sum(n_muavs) * nM + sum(n_cuavs) * nN) * sum(horizons) * per,
                    variables=T * (4 * N + 3 * M + 2 * N * M + 21) if ocp else 0, methods=methods)


def scenario_work(sc: Scenario, methods: int, ocp: bool) -> WorkSize:
    """The size of a comparison of `sc` (its runs)."""
    return work_size([sc.horizon], [sc.n], [sc.m], 1, sc.runs, methods, ocp)


def grid_work(base: Scenario, grid: dict[str, list], methods: int, ocp: bool) -> WorkSize:
    """The size of a sweep of `grid` (dotted field -> values) around `base`, its runs at every point.  Values
    that are not integers are left out here: the scenario's validation rejects them afterwards."""
    def counts(field: str, default: int) -> list[int]:
        values = [v for v in grid.get(field, [default]) if isinstance(v, int) and not isinstance(v, bool)]
        return values or [default]
    others = 1
    for field, values in grid.items():
        if field not in ("horizon", "fleet.n_muav", "fleet.n_cuav"):
            others *= len(values)
    return work_size(counts("horizon", base.horizon), counts("fleet.n_muav", base.n),
                     counts("fleet.n_cuav", base.m), others, base.runs, methods, ocp)


def confirm_work(size: WorkSize, confirmed: bool, prog: str) -> str:
    """The work-size line to print (also with --quiet) before a run above WORK_NOTICE ("" for a smaller one);
    UsageError above WORK_CONFIRM unless `confirmed` (``--yes``)."""
    if size.agent_slots > WORK_CONFIRM and not confirmed:
        raise UsageError(f"work: {size.text()}, above {WORK_CONFIRM:,} agent-slots (docs/scenario.md): add --yes "
                         "to run it")
    return f"{prog}: work: {size.text()}" if size.agent_slots > WORK_NOTICE else ""
