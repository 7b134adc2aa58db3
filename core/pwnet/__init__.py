"""Stage 3 — PW-Net with fixed prototypes, its prototype sources and the ``ppa pwnet`` command.

The names below load with their module on first use (:mod:`core.lazy`): the torch-free
modules (``primitives``, ``prototype_set``) import without torch.
"""

from core.lazy import lazy_exports

_EXPORTS = {
    "split_rows": "core.data.split", "PWNetConfig": "core.pwnet.config",
    "PWNetRunConfig": "core.pwnet.config", "OutputSpec": "core.pwnet.model", "PWNet": "core.pwnet.model",
    "PWNetModule": "core.pwnet.model", "PWNetPolicy": "core.pwnet.policy",
    "fixed_weights": "core.pwnet.primitives", "output_class": "core.pwnet.primitives",
    "pwnet_similarity": "core.pwnet.primitives", "Prototypes": "core.pwnet.prototypes",
    "select_prototypes": "core.pwnet.prototypes", "fidelity": "core.pwnet.run",
    "fit_on_prototypes": "core.pwnet.run", "run_pwnet": "core.pwnet.run", "train_pwnet": "core.pwnet.run",
    "Task": "core.pwnet.task", "load_run_policy": "core.pwnet.task", "load_task": "core.pwnet.task",
}
__all__ = [
    "OutputSpec", "PWNet", "PWNetConfig", "PWNetModule", "PWNetPolicy", "PWNetRunConfig",
    "Prototypes", "Task", "fidelity", "fit_on_prototypes", "load_run_policy", "load_task", "fixed_weights", "output_class", "run_pwnet",
    "pwnet_similarity", "select_prototypes", "split_rows", "train_pwnet",
]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
