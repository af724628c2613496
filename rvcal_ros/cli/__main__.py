"""``python -m rvcal_ros.cli``: the rvcal command line."""
import sys

from . import main

sys.exit(main())
