"""The DDS environment every testbed process gets: by default, discovery and transport on this
machine only.

Multi-host use is an explicit opt-in, :class:`DdsScope` ``("subnet", interface=ADDR)``: DDS then
discovers and sends on that one IPv4 interface (UDP only: no shared memory, which would silently
keep traffic on one host), with optional unicast discovery peers (``ROS_STATIC_PEERS``) where
multicast does not pass. Nothing in the project turns it on by itself: it is a parameter of the
launcher and the ``--dds-scope`` option of ``ncs launch``.
"""
from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from ncs_core.errors import NCSValueError

_SUBNET_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by ncs_bringup.dds for an explicit multi-host opt-in: UDPv4 on {iface} only, no
     shared memory, built-in transports off. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ncs_udp_subnet</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>{iface}</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ncs_subnet" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ncs_udp_subnet</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


@dataclass(frozen=True)
class DdsScope:
    """Where the testbed's DDS participants may discover each other and send.

    Parameters
    ----------
    kind : {"localhost", "subnet"}
        ``"localhost"`` (default): loopback UDP and shared memory, ``ROS_AUTOMATIC_DISCOVERY_RANGE
        =LOCALHOST``. ``"subnet"``: the explicit multi-host opt-in.
    interface : str
        ``"subnet"`` only: the IPv4 address of this host's interface to use (and no other).
    peers : tuple of str
        ``"subnet"`` only: other hosts' addresses for unicast discovery (``ROS_STATIC_PEERS``).
    """

    kind: str = "localhost"
    interface: str | None = None
    peers: tuple = ()

    def __post_init__(self) -> None:
        if self.kind not in ("localhost", "subnet"):
            raise NCSValueError("dds scope", "'localhost' or 'subnet'", self.kind)
        if self.kind == "localhost":
            if self.interface is not None or self.peers:
                raise NCSValueError("dds scope", "no interface or peers with 'localhost' (they need 'subnet')",
                                    (self.interface, self.peers))
            return
        for what, addr in [("dds interface", self.interface)] + [("dds peer", p) for p in self.peers]:
            try:
                ip = ipaddress.IPv4Address(str(addr))
            except ValueError:
                raise NCSValueError(what, "an IPv4 address", addr) from None
            if what == "dds interface" and (ip.is_loopback or ip.is_unspecified or ip.is_multicast):
                raise NCSValueError(what, "the address of a real interface (not loopback, 0.0.0.0 or multicast)",
                                    addr)
        object.__setattr__(self, "peers", tuple(str(p) for p in self.peers))

    @property
    def local(self) -> bool:
        return self.kind == "localhost"

    def profile(self, directory: str | Path | None = None) -> Path:
        """The Fast DDS profile file for this scope (written, atomically, for ``subnet``)."""
        if self.local:
            return profile_path()
        from ncs_core.process import private_dir, runtime_root
        d = private_dir(directory) if directory else private_dir(runtime_root() / "dds")
        p = d / f"fastdds_subnet_{self.interface}.xml"
        tmp = p.with_name(p.name + f".{os.getpid()}.tmp")
        tmp.write_text(_SUBNET_XML.format(iface=self.interface))
        tmp.replace(p)
        return p


def profile_path() -> Path:
    """The loopback-only Fast DDS profile, as installed: ``share/ncs_bringup/dds/fastdds_localhost.xml``
    (from ``ros2_ws/dds/``, by setup.py's ``data_files``), found through the ament index."""
    from ncs_core.share import package_file
    return package_file("ncs_bringup", "dds", "fastdds_localhost.xml")


_UDP_LOOPBACK_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by ncs_bringup.dds for a process that must leave nothing in /dev/shm if it is killed
     (the orchestrator): loopback UDP only, no shared memory, built-in transports off. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ncs_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ncs_localhost_udp" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ncs_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def udp_only_profile() -> Path:
    """A loopback-only Fast DDS profile without shared memory, in this user's runtime folder.

    For the orchestrating process: its participant carries only the control plane, and a process
    killed with SIGKILL cannot remove its shared-memory segments (the nodes, which can be killed
    too, are cleaned up after by the launcher, :func:`ncs_core.process.clean_shm`)."""
    from ncs_core.process import private_dir, runtime_root
    p = private_dir(runtime_root() / "dds") / "fastdds_localhost_udp.xml"
    if not p.exists() or p.read_text() != _UDP_LOOPBACK_XML:
        tmp = p.with_name(p.name + f".{os.getpid()}.tmp")
        tmp.write_text(_UDP_LOOPBACK_XML)
        tmp.replace(p)
    return p


def local_env(domain_id: int | None = None, base: dict | None = None, scope: DdsScope | None = None,
              shm: bool = True) -> dict:
    """Environment for a node process: by default localhost discovery and the loopback-only Fast
    DDS profile (``scope`` opts into another, see :class:`DdsScope`), and a domain id (default:
    ``ROS_DOMAIN_ID`` if set, else derived from this process id, so that parallel runs do not
    meet)."""
    scope = scope or DdsScope()
    env = dict(os.environ if base is None else base)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)  # let the child's venv bootstrap run
    profile = str(scope.profile() if shm or not scope.local else udp_only_profile())
    # LOCALHOST makes rmw_fastrtps choose the transports itself (loopback UDP and shared memory);
    # a process without shared memory keeps the range to the profile, whose only interface is
    # 127.0.0.1, so it stays on this machine just the same
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST" if scope.local and shm else "SUBNET"
    env.pop("ROS_STATIC_PEERS", None)
    if scope.peers:
        env["ROS_STATIC_PEERS"] = ";".join(scope.peers)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = profile
    env["FASTDDS_DEFAULT_PROFILES_FILE"] = profile
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    elif not env.get("ROS_DOMAIN_ID"):  # keep the user's domain; else one of our own per run
        env["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 200)
    if not env.get("ROS_LOG_DIR"):  # rcl's own log files: this user's private runtime folder
        from ncs_core.process import private_dir, runtime_root
        env["ROS_LOG_DIR"] = str(private_dir(runtime_root() / "ros-logs"))
    env["PYTHONUNBUFFERED"] = "1"
    return env


_KEYS = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
         "RMW_IMPLEMENTATION", "ROS_DOMAIN_ID", "ROS_LOG_DIR")


def apply_local_env(domain_id: int | None = None, scope: DdsScope | None = None, shm: bool = False) -> dict:
    """Set the same variables in this process (before ``rclpy.init``); by default without shared
    memory (:func:`udp_only_profile`): this is the orchestrating process."""
    env = local_env(domain_id, scope=scope, shm=shm)
    for k in _KEYS:
        os.environ[k] = env[k]
    if "ROS_STATIC_PEERS" in env:
        os.environ["ROS_STATIC_PEERS"] = env["ROS_STATIC_PEERS"]
    else:
        os.environ.pop("ROS_STATIC_PEERS", None)
    return env
