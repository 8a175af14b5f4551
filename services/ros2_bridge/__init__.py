"""The ROS 2 bridge (``twr-ros2-bridge``): a ROS 2 robot over rmw_zenoh, driven by the planner
as the simulator's robots are, without a ROS install (docs/ROS2.md).

- :mod:`.settings`: the settings and the command line;
- :mod:`.tracking`: the pose-tracking law (Kanayama et al., ICRA 1990);
- :mod:`.limits`: a command within the robot's limits and on its firmware's grid;
- :mod:`.odometry`: the odometry's consistency checks (jumps, clock jumps, rebase);
- :mod:`.goals`: ROS goals (PoseStamped, Path) as the planner's goals;
- :mod:`.plan_path`: the planned path for RViz from the trajectory document;
- :mod:`.reports`: rate-limited reports of bad input;
- :mod:`.core`: one robot's logic, no Zenoh (references, watchdog, zero twists, state);
- :mod:`.service`: the Zenoh glue, the command loop and ``main``.
"""

from .service import main
from .settings import build_parser

__all__ = ["build_parser", "main"]
