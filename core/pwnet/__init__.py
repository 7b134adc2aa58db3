"""Stage 3 — PW-Net with fixed prototypes, its prototype sources and the ``ppa pwnet`` command."""

from core.data.split import split_rows
from core.pwnet.config import PWNetConfig, PWNetRunConfig
from core.pwnet.model import OutputSpec, PWNet, PWNetModule
from core.pwnet.policy import PWNetPolicy
from core.pwnet.primitives import fixed_weights, output_class, pwnet_similarity
from core.pwnet.prototypes import Prototypes, select_prototypes
from core.pwnet.run import fidelity, fit_on_prototypes, run_pwnet, train_pwnet
from core.pwnet.task import Task, load_run_policy, load_task

__all__ = [
    "OutputSpec", "PWNet", "PWNetConfig", "PWNetModule", "PWNetPolicy", "PWNetRunConfig",
    "Prototypes", "Task", "fidelity", "fit_on_prototypes", "load_run_policy", "load_task", "fixed_weights", "output_class", "run_pwnet",
    "pwnet_similarity", "select_prototypes", "split_rows", "train_pwnet",
]
