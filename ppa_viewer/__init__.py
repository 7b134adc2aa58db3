"""PPA Viewer: the ``ppa`` command line and the viser app."""
