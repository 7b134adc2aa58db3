"""PPA engine: policy adapters, rollout datasets, prototype discovery and PW-Net.

Nothing in this package imports a UI library; the viser app lives in ``ppa_viewer``.
"""

__version__ = "0.1.0"
