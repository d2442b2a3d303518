"""The DDS environment every testbed process gets: discovery and transport on this machine only."""
from __future__ import annotations

import os
from pathlib import Path


def profile_path() -> Path:
    here = Path(__file__).resolve()
    for parent in here.parents:
        p = parent / "ros2_ws" / "dds" / "fastdds_localhost.xml"
        if p.exists():
            return p
    raise FileNotFoundError("ros2_ws/dds/fastdds_localhost.xml not found above " + str(here))


def local_env(domain_id: int | None = None, base: dict | None = None) -> dict:
    """Environment for a node process: localhost discovery, the loopback-only Fast DDS profile,
    a domain id (default: ``ROS_DOMAIN_ID`` if set, else derived from this process id, so that
    parallel runs do not meet)."""
    env = dict(os.environ if base is None else base)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)  # let the child's venv bootstrap run
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile_path())
    env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile_path())
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    elif not env.get("ROS_DOMAIN_ID"):  # keep the user's domain; else one of our own per run
        env["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
    env.setdefault("ROS_LOG_DIR", str(Path(env.get("TMPDIR", "/tmp")) / "ncs-ros-logs"))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def apply_local_env(domain_id: int | None = None) -> dict:
    """Set the same variables in this process (before ``rclpy.init``)."""
    env = local_env(domain_id)
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
              "RMW_IMPLEMENTATION", "ROS_DOMAIN_ID", "ROS_LOG_DIR"):
        os.environ[k] = env[k]
    return env
