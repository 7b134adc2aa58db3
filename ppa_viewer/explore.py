"""``ppa explore``: the main job — the whole pipeline on a policy, then the viewer."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from core.pipeline import PipelineConfig, prepare_run


@dataclass
class ExploreConfig(PipelineConfig):
    """Collect, discover, train PW-Nets (each stage cached in the run directory), then open the viewer."""

    host: str = "127.0.0.1"
    """Address the viewer binds (127.0.0.1: this machine only)."""
    port: int = 8080
    """Viewer port (the next free one is taken if busy)."""
    projection: Literal["umap", "pca"] = "umap"
    """Projection to 3-D (UMAP is cached under RUN/cache/ after the first start)."""
    serve: bool = True
    """Open the viewer after the pipeline (--no-serve only prepares the run)."""


def explore(cfg: ExploreConfig) -> str | None:
    """Prepare the run, then serve the viewer until interrupted."""
    run = prepare_run(cfg)
    if not cfg.serve:
        return f"run ready at {run}; open it with: ppa view {run}"
    from ppa_viewer.app.server import ViewConfig, view

    view(ViewConfig(run=run, host=cfg.host, port=cfg.port, projection=cfg.projection, seed=cfg.seed,
                    threads=cfg.threads))
    return None
