"""``python -m twr.services.ros2_bridge``."""

import sys

from .service import main

sys.exit(main())
