"""The user study engine: OOD environments, scenarios, storage, sessions and analysis.

Importing this package registers the study's gymnasium environments
(``PPA/CarRacingObstacles-v0``, ``PPA/CarRacingShapes-v0``). Nothing here imports viser.
"""

from __future__ import annotations

from core.study import envs as envs  # noqa: F401  (registers the environments)
