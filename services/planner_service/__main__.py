"""``python -m twr.services.planner_service``."""

import sys

from .service import main

sys.exit(main())
