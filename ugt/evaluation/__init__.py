"""Evaluation of the student (and teachers): success per split, grasp diversity, the report (``ugt eval``)."""

from ugt.evaluation.diversity import diversity, plot_diversity
from ugt.evaluation.evaluate import SPLIT_NAMES, EvalConfig, evaluate, run_batch, run_eval
from ugt.evaluation.policies import POLICIES, Policy, StudentPolicy, make_policy
from ugt.evaluation.report import PAPER, write_report

__all__ = ["EvalConfig", "SPLIT_NAMES", "evaluate", "run_batch", "run_eval", "diversity", "plot_diversity",
           "Policy", "StudentPolicy", "POLICIES", "make_policy", "PAPER", "write_report"]
