"""``python -m twr.simulator``."""

import sys

from .service import main

sys.exit(main())
