"""The twr services: the wire protocol (``wire``), the common runtime (``runtime``), the
daemons (``planner_service``, ``monitor``, ``router``) and the tools (``tools``)."""
