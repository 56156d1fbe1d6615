"""Measuring estimators and recordings: ATE/RPE with alignment, characterization, profiling, sweeps.

Numbers agree with evo on evo's own test data (see ``tests/eval``); nothing here calls evo.
"""

from fusionkit.eval.align import ALIGNMENTS, align, align_first_pose, align_posyaw, umeyama
from fusionkit.eval.characterize import Characterization, characterize
from fusionkit.eval.evaluate import EvalOptions, EvalResult, evaluate
from fusionkit.eval.metrics import DeltaSpec, Poses, Stats, associate, parse_delta, rpe, rpe_pairs
from fusionkit.eval.profile import summarize_profile
from fusionkit.eval.sweep import sweep

__all__ = [
    "ALIGNMENTS",
    "Characterization",
    "DeltaSpec",
    "EvalOptions",
    "EvalResult",
    "Poses",
    "Stats",
    "align",
    "align_first_pose",
    "align_posyaw",
    "associate",
    "characterize",
    "evaluate",
    "parse_delta",
    "rpe",
    "rpe_pairs",
    "summarize_profile",
    "sweep",
    "umeyama",
]
