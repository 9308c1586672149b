"""The commands `compare` and `rhao-bench` and ``python -m compare``: `compare.cli.main`, imported here.

The heavy imports (numpy, CasADi, pandas) come after the command line is parsed, so ``compare --help`` answers
at once; a Ctrl-C during them, or at any other moment outside the run itself (whose own messages say what was
kept), ends the command with one line and exit status 130, never a traceback.
"""

import sys


def main(argv: list[str] | None = None) -> int:
    prog = "compare sweep" if (sys.argv[1:] if argv is None else argv)[:1] == ["sweep"] else "compare"
    try:
        from .cli import main as run

        return run(argv)
    except KeyboardInterrupt:
        print(f"\n{prog}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
