"""The prototype explorer behind ``ppa view`` (viser). Entry points: :class:`ViewConfig`, :func:`view`."""

from ppa_viewer.app.server import App, ViewConfig, view

__all__ = ["App", "ViewConfig", "view"]
