"""The bridge's DDS participant: the ROS 2 topic names, the QoS of ROS 2's profiles, and Cyclone
DDS kept on the loopback unless the user configured it.

ROS 2 over rmw_cyclonedds_cpp names a topic ``/name`` ``rt/name`` in DDS and gives it the
message's IDL type name (:mod:`.msgs`). The QoS profiles are ROS 2's (rmw/qos_profiles.h):

- :data:`DEFAULT`: reliable, volatile, keep last 10 (``rmw_qos_profile_default``);
- :data:`SENSOR_DATA`: best effort, volatile, keep last 5 (``rmw_qos_profile_sensor_data``);
- :data:`LATCHED`: reliable, transient local, keep last 1 (robot_state_publisher's
  ``/robot_description``: a subscriber that joins later still gets it).

Cyclone DDS reads its configuration from ``CYCLONEDDS_URI``. When the environment has none,
:func:`participant` creates the domain with :data:`LOOPBACK_CONFIG` (the process's environment
is left as it is): the loopback
interface, no multicast, unicast discovery of the participants on 127.0.0.1 (the daemon's
unit has no network). A ROS 2 machine elsewhere needs a ``CYCLONEDDS_URI`` of the user's choosing
(docs/ROS2.md).
"""

from __future__ import annotations

import logging
import os
from typing import Any

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.util import duration

log = logging.getLogger("rakcd.ros2")

#: the Cyclone DDS configuration used when CYCLONEDDS_URI is not set: loopback only, no
#: multicast, peers found by unicast on 127.0.0.1 (participant indices 0..31)
LOOPBACK_CONFIG = (
    "<CycloneDDS><Domain Id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/>"
    "</Interfaces><AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>31"
    "</MaxAutoParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers></Discovery>"
    "</Domain></CycloneDDS>")

DEFAULT = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
              Policy.History.KeepLast(10))
SENSOR_DATA = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                  Policy.History.KeepLast(5))
LATCHED = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
              Policy.Durability.TransientLocal, Policy.History.KeepLast(1))


def dds_topic(ros_name: str) -> str:
    """The DDS topic of a ROS 2 topic name (``/joint_states`` -> ``rt/joint_states``)."""
    return "rt/" + ros_name.lstrip("/")


def under(namespace: str, name: str) -> str:
    """``name`` in ``namespace`` (``/servo_node``, ``status`` -> ``/servo_node/status``; the
    root namespace ``/`` gives ``/status``)."""
    return namespace.rstrip("/") + "/" + name


def config_source() -> str:
    """Where this process's Cyclone configuration comes from (for the log and the docs)."""
    return "CYCLONEDDS_URI" if os.environ.get("CYCLONEDDS_URI") else "loopback default"


def participant(domain_id: int) -> tuple[Any, Any]:
    """(domain, participant) on ``domain_id``: the domain configured by :data:`LOOPBACK_CONFIG`
    when the environment gives Cyclone no configuration (None: Cyclone's own from
    CYCLONEDDS_URI). Keep the domain as long as the participant."""
    domain = _domains.get(domain_id)
    if domain is None and not os.environ.get("CYCLONEDDS_URI"):
        domain = _domains[domain_id] = Domain(domain_id, LOOPBACK_CONFIG)
    return domain, DomainParticipant(domain_id)


#: the domains this process configured (Cyclone takes one configuration per domain and process)
_domains: dict[int, Any] = {}
