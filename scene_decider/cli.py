"""`scene-decider <subcommand>`: the offline tool (data collection, training, evaluation, reports).

Each subcommand lives in its own module with a ``main(argv: list[str] | None) -> int`` function
and is imported only when it is run, so ``scene-decider --help`` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

#: subcommand -> (module with main(argv), one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "collect": ("sumo_bridge.collect", "collect an offline dataset in SUMO with the random-lane-change rule agent"),
    "train": ("scene_decider.training.cli", "train clipped double-Q policies offline on a dataset"),
    "evaluate": ("scene_decider.evaluation.cli", "evaluate agents on the fixed-seed evaluation protocol"),
    "experiment": ("scene_decider.evaluation.experiment", "architectures x seeds x hyperparameters on Ray"),
    "report": ("scene_decider.evaluation.report", "turn result tables into docs/results.md and plots"),
    "export-onnx": ("scene_decider.export", "export a saved policy to ONNX and check it against PyTorch"),
    "dataset-from-bag": ("scene_decider.recorded_dataset", "turn recorded rosbag2 bags into an offline dataset"),
    "recover-bag": ("scene_decider.recover_bag", "write what a killed recorder left into a finalized bag"),
}


def _parser() -> argparse.ArgumentParser:
    width = max(len(name) for name in SUBCOMMANDS)
    epilog = "subcommands:\n" + "\n".join(
        f"  {name:<{width}}  {help_}" for name, (_, help_) in SUBCOMMANDS.items()
    ) + "\n\nRun 'scene-decider <subcommand> --help' for the options of one subcommand."
    parser = argparse.ArgumentParser(
        prog="scene-decider",
        description="Offline tool of scene_decider: collect, train, evaluate, report.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("subcommand", choices=sorted(SUBCOMMANDS), metavar="subcommand")
    parser.add_argument("args", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ns = _parser().parse_args(argv[:1] if argv and not argv[0].startswith("-") else argv)
    module_name, _ = SUBCOMMANDS[ns.subcommand]
    try:
        module = importlib.import_module(module_name)
        return int(module.main(argv[1:]) or 0)
    except BaseException as exc:
        if isinstance(exc, SystemExit) or not _from_ctrl_c(exc):
            raise
        # Ctrl-C that the subcommand did not handle itself (during imports and start-up, before a trainer
        # installs its SIGINT handler): one line and 130 instead of a traceback
        print(f"scene-decider {ns.subcommand}: interrupted (Ctrl-C); rerun the same command to resume",
              file=sys.stderr)
        return 130


def _from_ctrl_c(exc: BaseException) -> bool:
    """``exc`` is a KeyboardInterrupt, or was raised while one propagated (a library import cut short by
    Ctrl-C can fail with another error, e.g. torch's RecursionError in a half-imported numpy)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__context__
    return False


if __name__ == "__main__":
    sys.exit(main())
