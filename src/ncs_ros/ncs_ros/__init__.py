"""ROS 2 plumbing of the NCS testbed's nodes (imported only by node modules; the models never do).

:mod:`~ncs_ros.rosnode` (QoS, executor, the spin loop with clean shutdown), :mod:`~ncs_ros.topics`
(names), :mod:`~ncs_ros.stamps` (sampling instants as ``builtin_interfaces/Time``),
:mod:`~ncs_ros.blocks` (``ncs_interfaces/LaneBlock``), :mod:`~ncs_ros.params` (parameters declared
with descriptors and ranges and validated on every set).
"""
