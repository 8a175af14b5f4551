"""The ring channels of the high-rate streams a service subscribes to.

States come at 60 Hz per robot (1200 messages/s for 20 robots): a Python callback per message
would take the GIL from the service's other threads each time.  The planner and the monitor
subscribe to ``state`` with a Zenoh ring channel instead (filled without Python) and drain it
from one thread every STATE_DRAIN_PERIOD; a full ring drops its oldest messages.
"""

from __future__ import annotations

STATE_DRAIN_PERIOD = 0.02  # [s]
# States kept between two drains: about 13 s of a 20-robot fleet at 60 Hz, so that a drain
# thread that waited for the CPU (the monitor runs at a lower priority) loses none.
STATE_RING = 16384
