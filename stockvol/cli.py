"""The ``stockvol`` command line: one entry point, one subcommand per task.

Each subcommand lives in its stage module as two functions, ``add_arguments(parser)`` and
``run(args) -> int``; :data:`SUBCOMMANDS` lists them.  Logging goes to stderr (or ``--log``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("stockvol.simulate", "generate a synthetic SkySat site with exact ground truth"),
    "inventory": ("stockvol.scenes", "discover the scenes of a site and write per-date inventories"),
    "demo": ("stockvol.demo", "simulate a site, run the workflow end to end and print the volume table"),
    "lock": ("stockvol.lock", "re-resolve requirements.lock from pyproject.toml and rewrite envs/stockvol.yaml"),
    "archive": ("stockvol.archive", "pack a run (config, code, lock, provenance, outputs, inputs) into one tar.gz"),
    "verify": ("stockvol.verify", "check an archive's inputs, re-run it and compare the outputs"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only the module of ``command`` (if given) is imported, so one broken or heavy
    stage module never stops the other subcommands."""
    parser = argparse.ArgumentParser(prog="stockvol", description=__doc__.splitlines()[0])
    parser.add_argument("--log", help="write the log to this file instead of stderr")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return parser


def setup_logging(log_file: str | None = None, verbose: bool = False) -> None:
    """Log records as ``time level module: message`` to ``log_file`` (append) or stderr."""
    handler: logging.Handler = logging.FileHandler(log_file) if log_file else logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if a in SUBCOMMANDS), None)
    args = build_parser(command).parse_args(argv)
    setup_logging(args.log, args.verbose)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
