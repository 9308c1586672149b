"""The command line of `compare` and its subcommand `compare sweep`, made from the fields of `compare.settings`.

Each field of `Selection`, `Settings` and `Execution` is one option of both commands, with the field's name
(``ocp_gap_tol`` -> ``--ocp-gap-tol``), type, default and help; `parse` returns the options the user gave
(nothing else: the defaults are the dataclasses'), which `compare.cli` turns into the settings objects.  Bad
input is a `UsageError` (one line), never argparse's usage dump.  Nothing heavy is imported: ``compare --help``
answers at once.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import types
import typing
from dataclasses import MISSING, dataclass, fields
from enum import StrEnum
from pathlib import Path

from .errors import UsageError
from .settings import Execution, Selection, Settings, flag, resumable

COMMON = (Selection, Settings, Execution)
DESCRIPTION = ("Run RHAO, the baselines B1-B4 and the whole-horizon OCP on the same Monte-Carlo realisations and "
               "report every method's optimality gap.")
SWEEP_DESCRIPTION = ("Run the comparison at every point of a grid of scenario fields, every point with the same "
                     "seeds, and plot each method's gap against each swept field.")


class Parser(argparse.ArgumentParser):
    """An argument parser that reports errors as `UsageError` (one line, no usage dump), without abbreviations,
    and that names an unknown ``--option`` as such (with the closest known one) before a subcommand could take
    its value for a command name."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("argument_default", argparse.SUPPRESS)
        self.known: set[str] = set()
        self.children: list[Parser] = []
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        self.known.update(action.option_strings)
        return action

    def error(self, message):
        raise UsageError(message)

    def check_options(self, argv: list[str], known: set[str]) -> None:
        for token in argv:
            if token == "--":
                break
            name = token.split("=", 1)[0]
            if name.startswith("--") and name not in known:
                close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
                self.error(f"unrecognized arguments: {name}" + (f" (did you mean {close[0]}?)" if close else ""))


def _shown(value) -> str:
    if isinstance(value, StrEnum):
        return value.value
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return "on" if value is True else str(value)


def _option(p: Parser, f, hint) -> None:
    """Add the option of field `f` (of type `hint`) to `p`."""
    if isinstance(hint, types.UnionType):                 # X | None
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
    default = f.default if f.default is not MISSING else None
    text = f.metadata["help"]
    if default is not None and default is not False and "default" not in text:
        text += f" (default: {_shown(default)})"
    kwargs = {"dest": f.name, "help": text.replace("%", "%%")}
    if hint is bool:
        kwargs["action"] = argparse.BooleanOptionalAction if default else "store_true"
    else:
        kwargs["metavar"] = f.metadata["metavar"]
        if isinstance(hint, type) and issubclass(hint, StrEnum):
            kwargs["metavar"] = "{" + ",".join(m.value for m in hint) + "}"
        elif hint in (int, float, Path):
            kwargs["type"] = hint
    p.add_argument(flag(f.name), **kwargs)


def add_common(p: Parser) -> Parser:
    """The options both commands share: one per field of `COMMON`."""
    for cls in COMMON:
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            _option(p, f, hints[f.name])
    return p


def _resume_help(what: str) -> str:
    flags = [flag(name) for name in resumable()]
    return f"{what} (its settings are reused; only {', '.join(flags[:-1])} and {flags[-1]} may differ)"


def build_parser() -> Parser:
    from .provenance import package_versions

    p = add_common(Parser(prog="compare", description=DESCRIPTION,
                          epilog="compare sweep FIELD=V1,V2,... runs the comparison over a grid of scenario fields "
                                 "(compare sweep --help)."))
    p.add_argument("--out", type=Path, help="output folder (default: results/compare): a new one, or an output "
                   "folder of rhao-bench, replaced as a whole when complete; any other existing folder is refused")
    p.add_argument("--resume", type=Path, metavar="DIR", help=_resume_help(
        "complete the interrupted comparison whose output folder is DIR, from the finished runs kept in "
        "DIR.partial/"))
    p.add_argument("--version", action="version", version=f"%(prog)s (rhao-bench) {package_versions()['rhao-bench']}")
    commands = p.add_subparsers(dest="command", title="commands", metavar="COMMAND", parser_class=Parser)
    sweep = add_common(commands.add_parser(
        "sweep", description=SWEEP_DESCRIPTION, help="the comparison over a grid of scenario fields, e.g. compare "
        "sweep fleet.n_muav=2,3,4 (compare sweep --help)"))
    from .grid import ALIASES

    sweep.add_argument("grid", nargs="*", metavar="FIELD=V1,V2,...",
                       help="a scenario field (dotted name, e.g. fleet.n_muav, energy.d_wpt, radio.rate_min, horizon; "
                            f"aliases {', '.join(f'{k}={v}' for k, v in ALIASES.items())}) and its values; several "
                            "fields make a full grid (--config gives the base point)")
    sweep.add_argument("--out", type=Path, help="output folder (default: results/sweep): a new one, or an output "
                       "folder of rhao-bench, replaced when complete; any other existing folder is refused")
    sweep.add_argument("--resume", type=Path, metavar="DIR", help=_resume_help(
        "continue the interrupted sweep of output folder DIR from DIR.partial/; without FIELD=... the sweep's "
        "own grid is reused"))
    p.children = [sweep]
    return p


@dataclass(frozen=True)
class Parsed:
    """A parsed command line: the command (``compare`` or ``sweep``) and the options given, by field name."""
    command: str
    given: dict
    argv: list[str]

    def of(self, cls) -> dict:
        """The options given that are fields of the dataclass `cls`."""
        names = {f.name for f in fields(cls)}
        return {k: v for k, v in self.given.items() if k in names}


def parse(argv: list[str] | None = None) -> Parsed:
    """Parse `argv` (default: the process's); `UsageError` for anything argparse refuses."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    parser.check_options(argv, parser.known.union(*(c.known for c in parser.children)))
    ns = vars(parser.parse_args(argv))
    command = ns.pop("command", None) or "compare"
    if command == "sweep" and argv[:1] != ["sweep"]:
        raise UsageError("'sweep' must come first: compare sweep [options]")
    return Parsed(command, ns, argv)
