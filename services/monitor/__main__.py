"""``python -m twr.services.monitor``."""

import sys

from .service import main

sys.exit(main())
