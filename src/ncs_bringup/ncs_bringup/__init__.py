"""Bring-up of the distributed ROS 2 testbed: DDS kept on this machine, the recorder, the
orchestration script, MCAP scoring and replay."""
