"""Names of the loop's topics and services (namespace ``/ncs``; docs/ros2.md)."""
from __future__ import annotations

NS = "/ncs"
#: single-lane protocol: ncs_interfaces/Sample (sensor, measurement, command), Ticks (actuation, output)
SINGLE = {"sensor": f"{NS}/sensor", "measurement": f"{NS}/measurement", "command": f"{NS}/command",
          "actuation": f"{NS}/actuation", "output": f"{NS}/output"}
#: lanes protocol: ncs_interfaces/LaneBlock on every topic
LANES = {k: f"{NS}/lanes/{k}" for k in SINGLE}
CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
RUN_EPISODE = f"{NS}/run_episode"
PLANT_RESET = f"{NS}/plant/reset"
RECORDER_CLOSE = f"{NS}/recorder/close"
PROTOCOLS = ("single", "lanes")


def prepare_service(node: str) -> str:
    """The ``~/prepare`` service (ncs_interfaces/srv/PrepareEpisode) of a project node."""
    return f"{NS}/{node}/prepare"


def topics(protocol: str) -> dict:
    """The data topics of ``protocol`` ("single" or "lanes")."""
    if protocol not in PROTOCOLS:
        from ncs_core.errors import NCSValueError
        raise NCSValueError("protocol", "'single' or 'lanes'", protocol)
    return SINGLE if protocol == "single" else LANES
