"""``python -m twr.services.navigator``."""

import sys

from .service import main

sys.exit(main())
