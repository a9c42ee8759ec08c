"""ROS 2 topics over DDS through cyclonedds: what a default ROS 2 install speaks, without ROS.

    transport = DdsTransport(domain_id=0, store)              # store: messages.MessageStore
    pub = transport.publisher("/agopp/detections", DETECTIONS, RELIABLE)
    pub.write(cdr_bytes)                                      # MessageStore.serialize's bytes
    sub = transport.subscriber("/camera/depth/image_raw", IMAGE, SENSOR_DATA)
    for cdr_bytes in sub.take(): ...
    transport.close()

How ROS 2's DDS layers (rmw_fastrtps, rmw_cyclonedds) name things, and so what this does:
- topic `/a/b` is the DDS topic `rt/a/b`;
- type `pkg/msg/Name` is the IDL struct `pkg::msg::dds_::Name_`, its nested types likewise;
  the structs are built here at run time from the rosbags type store's field definitions, so
  any type the store knows (vision_msgs included) goes over DDS;
- the payload is XCDR1 (plain CDR, little-endian), the encoding rosbags writes. The bytes go to
  and come from cyclonedds' C layer as they are (`ddspy_write`, `ddspy_take`, what its DataWriter
  and DataReader call after their own Python serialization): that serialization turns a uint8
  sequence into a list of ints, 20-30 ms for one 640x400 depth image. tests/ros2 checks that the
  structs' own serialization gives the same bytes;
- the writer and reader announce `typehash=RIHS01_...;` in their user data, as rmw does from Iron on.

QoS (ROS 2's profiles): SENSOR_DATA is best effort, keep last 5, volatile (rmw_qos_profile_sensor_data);
RELIABLE is reliable, keep last 10, volatile (the default profile).

cyclonedds is an optional extra (`pip install 'agopp[ros2]'`), imported only in this module.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..errors import AgoppError

SENSOR_DATA = "sensor"
RELIABLE = "reliable"
QOS_NAMES = (SENSOR_DATA, RELIABLE)
MAX_DOMAIN_ID = 232  # ROS 2's limit (the DDS port formula runs out above it)
_BASE_TYPES = {
    "bool": "bool", "byte": "byte", "char": "uint8", "int8": "int8", "uint8": "uint8", "int16": "int16",
    "uint16": "uint16", "int32": "int32", "uint32": "uint32", "int64": "int64", "uint64": "uint64",
    "float32": "float32", "float64": "float64",
}


def import_cyclonedds():
    try:
        import cyclonedds._clayer
        import cyclonedds.core
        import cyclonedds.domain
        import cyclonedds.idl
        import cyclonedds.idl.types
        import cyclonedds.pub
        import cyclonedds.qos
        import cyclonedds.sub
        import cyclonedds.topic
        import cyclonedds.util
    except ImportError:
        raise AgoppError("ROS 2 over DDS needs cyclonedds, which is not installed: pip install 'agopp[ros2]'") from None
    return cyclonedds


def dds_topic_name(topic: str) -> str:
    """ROS 2 `/a/b` -> DDS `rt/a/b`."""
    return "rt/" + topic.lstrip("/")


def dds_type_name(msgtype: str) -> str:
    """`pkg/msg/Name` -> `pkg::msg::dds_::Name_`."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def check_topic_name(topic: str, option: str) -> str:
    """A fully qualified ROS 2 topic name: `/` then tokens of letters, digits and `_`, split by `/`,
    none starting with a digit (ROS 2's rules, without substitutions)."""
    tokens = topic[1:].split("/") if topic.startswith("/") else None
    if not tokens or any(not t or not (t.replace("_", "a").isalnum() and t.isascii()) or t[0].isdigit()
                         or "__" in t for t in tokens):
        raise AgoppError(f"{option} {topic!r}: expected a ROS 2 topic name like /camera/depth/image_raw")
    return topic


class IdlTypes:
    """IDL struct classes made from a rosbags type store's field definitions, one per ROS type."""

    def __init__(self, store, cyclonedds):
        self.store = store  # messages.MessageStore
        self.dds = cyclonedds
        self.classes: dict[str, type] = {}

    def struct(self, msgtype: str) -> type:
        if msgtype not in self.classes:
            types = self.dds.idl.types
            _, fields = self.store.store.fielddefs[msgtype]
            annotations = {name: self._field_type(spec, types) for name, spec in fields}
            name = msgtype.replace("/", "_")
            self.classes[msgtype] = self.dds.idl.make_idl_struct(name, dds_type_name(msgtype), annotations)
        return self.classes[msgtype]

    def _field_type(self, spec, types):
        node, detail = spec
        kind = getattr(node, "name", node)
        if kind == "BASE":
            base, bound = detail
            if base == "string":
                return types.bounded_str[bound] if bound else str
            return getattr(types, _BASE_TYPES[base]) if base != "bool" else bool
        if kind == "NAME":
            return self.struct(detail)
        sub, length = detail
        inner = self._field_type(sub, types)
        if kind == "ARRAY":
            return types.array[inner, length]
        return types.sequence[inner, length] if length else types.sequence[inner]


@dataclass
class DdsPublisher:
    writer: object
    clayer: object
    topic: str

    def write(self, cdr: bytes) -> None:
        padded = cdr.ljust((len(cdr) + 3) & ~3, b"\0")  # as DataWriter.write pads
        ret = self.clayer.ddspy_write(self.writer._ref, padded)
        if ret < 0:
            raise AgoppError(f"DDS write on {self.topic} failed (return code {ret})")

    def n_matched(self) -> int:
        return len(self.writer.get_matched_subscriptions())

    def wait_for_acks(self, timeout_s: float, duration) -> bool:
        try:
            return bool(self.writer.wait_for_acks(duration(seconds=timeout_s)))
        except AttributeError:  # cyclonedds 11.0.1 raises this where it means to return False on a timeout
            return False


@dataclass
class DdsSubscriber:
    reader: object
    clayer: object
    mask: int
    topic: str

    def take(self, n: int = 16) -> list[bytes]:
        """Up to n waiting messages as CDR bytes (oldest first); [] when none wait."""
        ret = self.clayer.ddspy_take(self.reader._ref, self.mask, n)
        if isinstance(ret, int):
            raise AgoppError(f"DDS take on {self.topic} failed (return code {ret})")
        return [bytes(data) for data, info in ret if info.valid_data]


class DdsTransport:
    """One DDS participant on a ROS domain; its publishers and subscribers."""

    def __init__(self, domain_id: int, store):
        if not 0 <= int(domain_id) <= MAX_DOMAIN_ID:
            raise AgoppError(f"--ros2-domain {domain_id}: expected 0..{MAX_DOMAIN_ID}")
        self.dds = import_cyclonedds()
        self.store = store
        self.types = IdlTypes(store, self.dds)
        self.participant = self.dds.domain.DomainParticipant(int(domain_id))
        self.publisher_entity = self.dds.pub.Publisher(self.participant)
        self.subscriber_entity = self.dds.sub.Subscriber(self.participant)
        self.topics = {}
        self.entities = []
        self.publishers: list[DdsPublisher] = []

    def qos(self, kind: str, msgtype: str):
        Policy, Qos, duration = self.dds.qos.Policy, self.dds.qos.Qos, self.dds.util.duration
        if kind not in QOS_NAMES:
            raise AgoppError(f"QoS {kind!r}: expected one of {', '.join(QOS_NAMES)}")
        reliability = Policy.Reliability.BestEffort if kind == SENSOR_DATA else \
            Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
        return Qos(reliability, Policy.History.KeepLast(5 if kind == SENSOR_DATA else 10),
                   Policy.Durability.Volatile,
                   Policy.DataRepresentation(use_cdrv0_representation=True),
                   Policy.Userdata(f"typehash={self.store.type_hash(msgtype)};".encode()))

    def _topic(self, topic: str, msgtype: str):
        key = (topic, msgtype)
        if key not in self.topics:
            self.topics[key] = self.dds.topic.Topic(self.participant, dds_topic_name(topic), self.types.struct(msgtype))
        return self.topics[key]

    def publisher(self, topic: str, msgtype: str, qos: str) -> DdsPublisher:
        writer = self.dds.pub.DataWriter(self.publisher_entity, self._topic(topic, msgtype), self.qos(qos, msgtype))
        self.entities.append(writer)
        self.publishers.append(DdsPublisher(writer, self.dds._clayer, topic))
        return self.publishers[-1]

    def subscriber(self, topic: str, msgtype: str, qos: str) -> DdsSubscriber:
        reader = self.dds.sub.DataReader(self.subscriber_entity, self._topic(topic, msgtype), self.qos(qos, msgtype))
        self.entities.append(reader)
        core = self.dds.core
        return DdsSubscriber(reader, self.dds._clayer, core.SampleState.Any | core.ViewState.Any | core.InstanceState.Any,
                             topic)

    def wait(self, subscribers: list[DdsSubscriber], timeout_s: float) -> None:
        """Until one of the subscribers has data, or timeout_s."""
        core = self.dds.core
        waitset = core.WaitSet(self.participant)
        conditions = [core.ReadCondition(s.reader, core.SampleState.NotRead | core.ViewState.Any |
                                         core.InstanceState.Any) for s in subscribers]
        for c in conditions:
            waitset.attach(c)
        try:
            waitset.wait(self.dds.util.duration(seconds=timeout_s))
        finally:
            for c in conditions:
                waitset.detach(c)

    def close(self, ack_timeout_s: float = 5.0) -> None:
        """A reliable writer's last messages reach its readers first (up to ack_timeout_s in all: a
        loaded machine repairs a lost fragment of a cloud in seconds, not milliseconds)."""
        deadline = time.monotonic() + ack_timeout_s
        for p in self.publishers:
            p.wait_for_acks(max(0.0, deadline - time.monotonic()), self.dds.util.duration)
        # cyclonedds deletes an entity's children with it: the participant takes every reader and writer
        self.publishers.clear()
        self.entities.clear()
        self.topics.clear()
        self.participant = None
