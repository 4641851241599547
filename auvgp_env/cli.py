"""The ``auvgp`` console script.

Each subcommand lives in the module of the concept it drives; that module defines
``add_cli_arguments(parser)`` and ``cli_main(args) -> int``. Modules are imported only
when their subcommand is used, so ``auvgp --help`` stays fast and a heavy dependency
(torch, gymnasium) is loaded only by the commands that need it.

Errors: a ``ValueError`` or ``OSError`` (missing, damaged or refused files, bad options, memory
limits) is one line on stderr and exit code 2. Signals: SIGTERM is raised as ``KeyboardInterrupt``
like SIGINT, so every command stops the same way (``train-map`` keeps its best map so far; a
write in progress removes its temporary file); an interruption the command does not handle is
the one line "interrupted" and exit code 130 (SIGINT) or 143 (SIGTERM), also while the
subcommand's modules are still being imported.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import signal
import sys
import threading
from collections.abc import Sequence

__all__ = ["COMMANDS", "build_parser", "main"]

# name -> (module, one-line help). Order is the order shown by ``auvgp --help``.
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("auvgp_env.sim.simulate", "simulate a lawnmower survey or a straight transect and write a mission file"),
    "propagate": ("auvgp_env.uncertainty.propagate", "propagate DR and sonar uncertainty to every beam (uncertain-input dataset)"),
    "train-map": ("maps.train", "train a DI or UI SVGP map on a mission, UI dataset or point cloud"),
    "calibrate-map": ("maps.calibrate", "score a map's variance on held-out survey lines and fit its calibration"),
    "import-map": ("maps.map_file", "import a GPyTorch SVGP checkpoint (paper code layout) as a map file"),
    "predict": ("maps.map_products", "predict a map at points (CSV) or on a grid (GeoTIFF/NetCDF): mean, std"),
    "table1": ("auvgp_env.experiments.table1", "regenerate the paper's Table I (map reconstruction and prediction)"),
    "localize": ("agents.localize", "run the SVGP particle filter over one mission"),
    "table2": ("auvgp_env.experiments.table2", "regenerate the paper's Table II (PF localization on DI vs UI maps)"),
    "default-maps": ("auvgp_env.envs.default_maps", "regenerate the bundled default DI and UI maps of the embedded default terrain"),
    "demo": ("auvgp_env.experiments.demo", "the end-to-end demo on the embedded default terrain"),
    "train-agent": ("auvgp_env.experiments.rl_train", "train an SB3 PPO/SAC policy on a held-out split's training episodes (rl-zoo3 YAML)"),
    "evaluate-agents": ("auvgp_env.experiments.rl_evaluate", "trained policies against the baselines on the test split: paired CIs, IQM"),
    "split-maps": ("auvgp_env.experiments.split_maps", "build and cache the per-terrain DI and UI maps of the RL splits' seabeds (--maps terrain-ui / terrain-di)"),
    "headroom": ("auvgp_env.experiments.headroom", "dead reckoning, the SVGP-PF and the PF on the true seabed on the same split episodes: paired errors and normalised scores"),
    "map-registration": ("auvgp_env.experiments.map_registration", "how far the split maps of each survey platform are shifted from the true seabed, and their held-out calibration"),
    "sweep-agents": ("auvgp_env.experiments.rl_sweep", "train-agent over seeds x envs x algos in a process pool (or Ray), resuming interrupted runs"),
}


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows defaults in every ``--help`` and keeps hand-wrapped descriptions."""


def _available() -> dict[str, tuple[str, str]]:
    """Subcommands whose module exists in this installation."""
    found = {}
    for name, (module, help_) in COMMANDS.items():
        if importlib.util.find_spec(module) is not None:
            found[name] = (module, help_)
    return found


def build_parser(load: str | None = None) -> argparse.ArgumentParser:
    """The top-level parser; the arguments of subcommand ``load`` are filled in from its module."""
    parser = argparse.ArgumentParser(
        prog="auvgp",
        description="SVGP bathymetric maps with uncertain inputs and SVGP-PF AUV localization.",
        formatter_class=_Formatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in _available().items():
        p = sub.add_parser(name, help=help_, description=help_, formatter_class=_Formatter)
        if name == load:
            importlib.import_module(module).add_cli_arguments(p)
    return parser


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every command stops the way it does on SIGINT."""


def _on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM handler: stop like SIGINT (train-map keeps its best map, writes clean up)."""
    raise _Terminated()


def _run(argv: list[str]) -> int:
    """Parse ``argv``, run the subcommand; bad input is one line on stderr and exit code 2."""
    commands = _available()
    name = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(load=name if name in commands else None)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(commands[args.command][0])
    try:
        return int(module.cli_main(args) or 0)
    except (ValueError, OSError) as exc:  # FileNotFoundError, FileExistsError and ResourceLimitError too
        # Bad input is reported as one clear line, not a traceback.
        print(f"auvgp {args.command}: error: {str(exc).strip() or type(exc).__name__}", file=sys.stderr)
        return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``auvgp``; returns the process exit code.

    SIGINT and SIGTERM, at any moment after this is called (the subcommand's imports
    included), print one line "interrupted" and give exit code 130 (SIGINT) or 143 (SIGTERM),
    unless the command handles the interruption itself (``train-map`` keeps its best map).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    in_main = threading.current_thread() is threading.main_thread()  # signals can only be set there
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if in_main else None
    try:
        return _run(argv)
    except KeyboardInterrupt as exc:
        print("interrupted", file=sys.stderr)
        return 143 if isinstance(exc, _Terminated) else 130
    finally:
        if in_main and previous is not None:  # None: a handler installed outside Python
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    raise SystemExit(main())
