"""Stage 3 — PW-Net with fixed prototypes, its prototype sources and the ``ppa pwnet`` command."""

from .config import PWNetConfig, PWNetRunConfig
from .model import OutputSpec, PWNet, PWNetModule, row_norm, similarity
from .policy import PWNetPolicy
from .prototypes import Prototypes, select_prototypes
from .run import fidelity, fit_on_prototypes, run_pwnet, train_pwnet
from .task import Task, load_run_policy, load_task, split_rows

__all__ = [
    "OutputSpec", "PWNet", "PWNetConfig", "PWNetModule", "PWNetPolicy", "PWNetRunConfig",
    "Prototypes", "Task", "fidelity", "fit_on_prototypes", "load_run_policy", "load_task", "row_norm", "run_pwnet",
    "select_prototypes", "similarity", "split_rows", "train_pwnet",
]
