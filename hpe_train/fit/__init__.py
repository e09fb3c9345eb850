"""SDF hand-model fitting by particle swarm optimisation (thesis §4): an estimator with the
interface the demo uses for every estimator (see ``estimator.py`` and docs/fit.md).

Modules: ``model`` (the hand model batched over particles), ``cloud`` (point cloud, K_alpha,
mirroring, scale), ``penalty`` (eq. 6 and the extra terms), ``pso`` (the optimiser and its
schedules), ``refine`` (Levenberg-Marquardt), ``estimator`` (``PSOEstimator``).
"""

from hpe_train.fit.estimator import FAILURES, FitConfig, HandEstimate, PSOEstimator
from hpe_train.fit.penalty import Weights
from hpe_train.fit.pso import THESIS_SCHEDULE, PSOParams, Stage, thesis_schedule

__all__ = ["FAILURES", "FitConfig", "HandEstimate", "PSOEstimator", "PSOParams", "Stage", "THESIS_SCHEDULE",
           "Weights", "thesis_schedule"]
