import sys

from ppa_viewer.app.server import main

sys.exit(main())
