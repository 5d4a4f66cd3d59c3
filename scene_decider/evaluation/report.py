"""`scene-decider report`: results tables -> docs/results.md, PNG figures, model-card sections.

The command; the work is in small modules:

- :mod:`.stats`         curves over traffic levels, the t-tests (over training runs), fast-lane share, decision quality
- :mod:`.figures`       the PNG figures (matplotlib)
- :mod:`.paper_claims`  the paper's comparisons, claims and budget; verdicts
- :mod:`.page`          loading the tables (one protocol per scenario) and the Markdown page
- :mod:`.model_card`    the evaluation section of a policy's MODEL_CARD.md

For each comparison of the paper the page draws mean speed vs number of vehicles, one curve per
agent group (and per action mask), with a band of one standard deviation over training runs where a
group has several, else over the scenarios of its single run. At the largest traffic level in the
tables it runs a two-sided t-test (over training runs where a group has several) for each of the paper's claims and states whether our numbers agree.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from scene_decider.evaluation.groups import GROUP_LABELS, display_label  # noqa: F401  (re-exported)
from scene_decider.evaluation.model_card import model_card_summary, update_model_card
from scene_decider.evaluation.page import ReportInputs, build_report, load_inputs  # noqa: F401
from scene_decider.evaluation.paper_claims import (  # noqa: F401
    COMPARISONS,
    Claim,
    Comparison,
    verdict,
)
from scene_decider.evaluation.results import ResultsError
from scene_decider.evaluation.stats import TestResult, claim_test, curve_stats  # noqa: F401

label = display_label  # the name older callers use


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scene-decider report", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("tables", nargs="+",
                        help="results directories (results.csv + manifest.json) or .csv/.parquet tables")
    parser.add_argument("--out", default="docs/results.md", help="Markdown page to write (default: %(default)s)")
    parser.add_argument("--figures", default="docs/figures", help="directory of the PNG figures (default: %(default)s)")
    parser.add_argument("--model-card", dest="model_cards", action="append", default=[], metavar="POLICY_DIR",
                        help="also rewrite the evaluation-summary section (only) of POLICY_DIR/MODEL_CARD.md "
                             "from this policy's rows (repeatable)")
    parser.add_argument("--section", dest="sections", action="append", default=[], metavar="MARKDOWN",
                        help="append this generated Markdown page (e.g. docs/results/learning_curves/table.md) "
                             "before 'Not evaluated' (repeatable)")
    args = parser.parse_args(argv)
    command = "scene-decider report " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    out_md, figures = Path(args.out), Path(args.figures)
    if out_md.is_dir():
        print(f"scene-decider report: --out {out_md}: is a directory (give the Markdown file to write)", file=sys.stderr)
        return 2
    if figures.exists() and not figures.is_dir():
        print(f"scene-decider report: --figures {figures}: exists and is not a directory", file=sys.stderr)
        return 2
    try:
        inputs = load_inputs(args.tables)
    except ResultsError as exc:
        print(f"scene-decider report: {exc}", file=sys.stderr)
        return 2
    sections = []
    for path in args.sections:
        try:
            sections.append((path, Path(path).read_text()))
        except (OSError, UnicodeDecodeError) as exc:
            print(f"scene-decider report: --section {path}: {exc}", file=sys.stderr)
            return 2
    try:
        build_report(inputs, out_md, figures, command, sections)
    except OSError as exc:
        print(f"scene-decider report: cannot write the report: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} and figures in {args.figures}")
    for policy_dir in args.model_cards:
        card = Path(policy_dir) / "MODEL_CARD.md"
        rel = os.path.relpath(Path(args.out).resolve(), card.parent.resolve())
        try:
            update_model_card(card, model_card_summary(inputs, policy_dir, command, rel))
        except ResultsError as exc:
            print(f"scene-decider report: {exc}", file=sys.stderr)
            return 2
        except (OSError, UnicodeDecodeError) as exc:
            print(f"scene-decider report: --model-card {policy_dir}: {card}: {exc}", file=sys.stderr)
            return 2
        print(f"updated the evaluation summary of {card}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
