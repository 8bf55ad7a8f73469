"""What a run shows people, from finished results only (nothing here runs inside a loop).

=========================  ===============================================================
module                     what it draws or writes
=========================  ===============================================================
:mod:`.figures`            the figure set of a run (:func:`make_figures`, :func:`build_figures`)
:mod:`.time_series`        per-controller time histories (Figs. 6–14), approximation error
:mod:`.bars`               the RMSE bars and the ablation bars
:mod:`.pretraining`        the pretraining convergence figure
:mod:`.end_effector`       the end-effector path, one panel per controller, and its error
:mod:`._plot_base`         what the figures share (canvas, legends, seeds, the joint grid)
:mod:`.tensorboard`        TensorBoard: one run per controller and pretraining method
:mod:`.tables`             results.md, the stdout summary, the pretraining/ablation tables
:mod:`.stats`              mean ± sample std, Student t intervals, distinct outcomes
:mod:`.style`              each controller's title, colour and order (one place)
=========================  ===============================================================
"""

from .tables import results_markdown, summary_table
from .tensorboard import TensorBoardLog


def __getattr__(name: str):
    # The figures import matplotlib (slow): only when asked for.
    if name in ("build_figures", "make_figures"):
        from . import figures

        return getattr(figures, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["TensorBoardLog", "build_figures", "make_figures", "results_markdown", "summary_table"]
