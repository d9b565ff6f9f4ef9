"""The ``frontend-eval`` command: a click group; each command is thin (parse, call the library, print)."""

from __future__ import annotations

import click

from frontend_eval import __version__
from frontend_eval.warning_lines import show_warnings_once

from .common import log_to_terminal
from .evaluate_cmd import evaluate
from .info_cmd import info
from .predict_cmd import predict
from .pseudo_labels_cmd import pseudo_labels
from .run_cmd import compare, run, table
from .synth_cmd import synth
from .track_cmd import track
from .train_cmd import train


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(__version__, prog_name="frontend-eval")
def main() -> None:
    """Dense monocular SLAM front-end with a learned outlier-mask prior (Zhang & Leonard, ICRA 2021):
    readers for KITTI / ScanNet / TUM RGB-D, synthetic sequences, and the paper's evaluation metrics."""
    show_warnings_once()  # afresh for each command (tests invoke several in one process)
    log_to_terminal()


main.add_command(info)
main.add_command(synth)
main.add_command(evaluate)
main.add_command(track)
main.add_command(run)
main.add_command(table)
main.add_command(compare)
main.add_command(train)
main.add_command(predict)
main.add_command(pseudo_labels)

if __name__ == "__main__":  # pragma: no cover
    main()
