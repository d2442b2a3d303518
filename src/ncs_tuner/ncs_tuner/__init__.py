"""Evolutionary tuning of PID / PI^lambda D^mu controllers on the noisy networked cost."""
from .cmaes import CMASolver
from .de import DESolver
from .ga import GASolver
from .problem import FOPID_BOUNDS, PID_BOUNDS, TuningProblem
from .solver import Solver, TuneResult
from .strategies import STRATEGIES
from .tune import ALGORITHMS, TuneReport, algorithm_name, make_solver, progress_printer, scipy_baseline, tune

__all__ = ["ALGORITHMS", "CMASolver", "DESolver", "FOPID_BOUNDS", "GASolver", "PID_BOUNDS", "STRATEGIES", "Solver",
           "TuneReport", "TuneResult", "TuningProblem", "algorithm_name", "make_solver", "progress_printer",
           "scipy_baseline", "tune"]
