"""The user study's web app (viser in study mode); see :mod:`ppa_viewer.study.app`."""
