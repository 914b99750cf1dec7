"""DDS transport for the bridge, through the ``cyclonedds`` Python package, as ROS 2's
middleware puts topics on the wire: DDS topic ``rt/<name>``, type
``<pkg>::msg::dds_::<Type>_``, CDR (XCDR1, little endian) payloads. rmw_cyclonedds and
rmw_fastrtps nodes (``ros2 topic echo``, RViz2, rclpy) see them as ROS topics.

Outgoing messages are serialised once by :func:`fwavsim.io.ros2.messages.serialize` (the
bytes the bag holds) and handed to the writer as they are. The DDS types that announce
them are generated from the same typestore's definitions, so their layout cannot differ.
"""

from __future__ import annotations

import os
from functools import cache

from cyclonedds._clayer import ddspy_write
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import make_idl_struct
from cyclonedds.idl import types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from rosbags.typesys.base import Nodetype

from fwavsim.io.ros2.messages import QOS_KINDS, TOPIC, serialize, typestore

# Cyclone on the loopback interface only, peers found by unicast to 127.0.0.1: no
# multicast leaves the machine (tests, one-machine setups). ROS 2 nodes on the same
# machine need ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (docs/ros2.md).
LOOPBACK_CONFIG = """<CycloneDDS><Domain id="any">
<General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
<AllowMulticast>false</AllowMulticast></General>
<Discovery><Peers><Peer address="127.0.0.1"/></Peers>
<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>100</MaxAutoParticipantIndex>
</Discovery></Domain></CycloneDDS>"""


_DOMAINS: dict[int, object] = {}  # the configured domains of this process


_BASE_TYPES = {
    "bool": bool,
    "byte": t.uint8,
    "char": t.uint8,
    "int8": t.int8,
    "uint8": t.uint8,
    "int16": t.int16,
    "uint16": t.uint16,
    "int32": t.int32,
    "uint32": t.uint32,
    "int64": t.int64,
    "uint64": t.uint64,
    "float32": t.float32,
    "float64": t.float64,
    "string": str,
}


def _field_type(spec):
    kind, rest = spec
    if kind == Nodetype.BASE:
        name, bound = rest
        return t.bounded_str[bound] if name == "string" and bound else _BASE_TYPES[name]
    if kind == Nodetype.NAME:
        return idl_type(rest)
    if kind == Nodetype.ARRAY:
        return t.array[_field_type(rest[0]), rest[1]]
    if kind == Nodetype.SEQUENCE:
        inner = _field_type(rest[0])
        return t.sequence[inner, rest[1]] if rest[1] else t.sequence[inner]
    raise ValueError(f"unsupported field {spec!r}")


@cache
def idl_type(msgtype: str):
    """The cyclonedds IdlStruct of ROS type ``msgtype`` (``pkg/msg/Name``), generated from
    the typestore's definition."""
    pkg, kind, name = msgtype.split("/")
    fields = typestore().fielddefs[msgtype][1]
    return make_idl_struct(
        f"{name}_", f"{pkg}::{kind}::dds_::{name}_", {f: _field_type(spec) for f, spec in fields}
    )


def dds_qos(kind: str):
    """The cyclonedds QoS of a topic QoS kind (:data:`fwavsim.io.ros2.messages.QOS_KINDS`)."""
    reliability, durability, depth = QOS_KINDS[kind]
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100))
        if reliability == "reliable"
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal
        if durability == "transient_local"
        else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
    )


class Transport:
    """One DDS participant in ``domain_id``; writers and readers of the bridge's topics by
    ROS name. ``loopback`` applies :data:`LOOPBACK_CONFIG` (unless ``CYCLONEDDS_URI`` is
    set, which always wins)."""

    def __init__(self, domain_id: int = 0, *, loopback: bool = False):
        if loopback and not os.environ.get("CYCLONEDDS_URI") and domain_id not in _DOMAINS:
            # A domain's configuration is set once per process, before its first participant.
            _DOMAINS[domain_id] = Domain(domain_id, LOOPBACK_CONFIG)
        self.participant = DomainParticipant(domain_id)
        self._topics: dict[str, object] = {}
        self.writers: dict[str, object] = {}
        self._refs: dict[str, int] = {}
        self.readers: dict[str, object] = {}

    def topic(self, name: str):
        """The DDS topic of ROS topic ``name``."""
        if name not in self._topics:
            spec = TOPIC[name]
            self._topics[name] = Topic(
                self.participant, "rt" + name, idl_type(spec.msgtype), qos=dds_qos(spec.qos)
            )
        return self._topics[name]

    def writer(self, name: str):
        """The DataWriter of ROS topic ``name`` with its table QoS, made on first use."""
        if name not in self.writers:
            self.writers[name] = DataWriter(
                self.participant, self.topic(name), qos=dds_qos(TOPIC[name].qos)
            )
        return self.writers[name]

    def reader(self, name: str, qos_kind: str | None = None):
        """The DataReader of ROS topic ``name``, made on first use with the QoS of ``qos_kind``
        (:data:`~fwavsim.io.ros2.messages.QOS_KINDS`; default: the topic's own)."""
        if name not in self.readers:
            self.readers[name] = DataReader(
                self.participant, self.topic(name), qos=dds_qos(qos_kind or TOPIC[name].qos)
            )
        return self.readers[name]

    def publish(self, name: str, msg) -> None:
        """Write ``msg`` (a typestore message) on topic ``name``."""
        self.publish_raw(name, serialize(name, msg))

    def publish_raw(self, name: str, cdr: bytes) -> None:
        """Write the CDR bytes ``cdr`` on topic ``name``."""
        ref = self._refs.get(name)
        if ref is None:
            ref = self._refs[name] = self.writer(name)._ref
        # DataWriter.write would serialise a cyclonedds sample; the bytes are ready. DDS
        # pads a payload to 4 bytes.
        ret = ddspy_write(ref, cdr.ljust((len(cdr) + 3) & ~3, b"\0"))
        if ret < 0:
            raise RuntimeError(f"DDS write on {name} failed ({ret})")

    def matched(self, name: str) -> int:
        """Readers matched with the writer of ``name`` now."""
        return len(self.writer(name).get_matched_subscriptions())

    def close(self) -> None:
        """Delete the participant and everything in it."""
        self.writers.clear()
        self._refs.clear()
        self.readers.clear()
        self._topics.clear()
        self.participant = None
