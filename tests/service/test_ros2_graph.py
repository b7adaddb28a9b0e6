"""ROS 2 graph discovery: rmw_zenoh liveliness tokens for the service's node, publishers and subscriptions."""

from __future__ import annotations

import re
import threading

import zenoh

from pureacl.app.doubles import localizer_factory
from service import ros2
from service.server import Service

TOPICS = {"images": {"front": "/car1/front/image_raw"}, "gps": "/car1/fix", "odom": "/car1/odom",
          "pose": "/car1/pose"}
TOKEN = re.compile(r"^@ros2_lv/(\d+)/([0-9a-f]+)/(\d+)/(\d+)/(NN|MP|MS)/([^/]+)/([^/]+)/([^/]+)"
                   r"(?:/([^/]+)/([^/]+)/(RIHS01_[0-9a-f]{64})/([^/]*))?$")


class Tokens:
    def __init__(self, session):
        self.alive: set[str] = set()
        self._cond = threading.Condition()
        self._sub = session.liveliness().declare_subscriber("@ros2_lv/**", self._on, history=True)

    def _on(self, sample) -> None:
        with self._cond:
            (self.alive.discard if sample.kind == zenoh.SampleKind.DELETE else self.alive.add)(str(sample.key_expr))
            self._cond.notify_all()

    def wait(self, pred, timeout: float = 10.0) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: pred(self.alive), timeout)

    def close(self) -> None:
        self._sub.undeclare()


def test_liveliness_tokens_announce_node_publisher_and_subscriptions(endpoint, client, drive1, make_conf):
    tokens = Tokens(client)
    svc = Service(make_conf(endpoint, drive1, ros2={"enabled": True, "domain": 7, "topics": {"car1": TOPICS}}),
                  localizer_factory=localizer_factory)
    try:
        svc.start()
        assert tokens.wait(lambda a: len(a) >= 5), f"tokens seen: {sorted(tokens.alive)}"
        zid = str(svc.session.zid())
        parsed = [TOKEN.match(k) for k in tokens.alive]
        assert all(parsed), [k for k, m in zip(tokens.alive, parsed) if not m]
        by_kind = {}
        for m in parsed:
            domain, tzid, nid, eid, kind, enclave, ns, node = m.groups()[:8]
            assert (domain, tzid, nid, enclave, ns, node) == ("7", zid, "0", "%", "%", "pureacl_svc_0")
            by_kind.setdefault(kind, []).append(m)
        assert len(by_kind["NN"]) == 1 and by_kind["NN"][0].group(9) is None
        (pub,) = by_kind["MP"]
        assert pub.group(9, 10, 11) == ("%car1%pose", "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_",
                                        ros2.type_hash(ros2.POSE_COV))
        assert pub.group(12).split(":")[0] == ""  # reliable (rmw_zenoh's default, left empty)
        subs = {m.group(9): m.group(10) for m in by_kind["MS"]}
        assert subs == {"%car1%front%image_raw": "sensor_msgs::msg::dds_::Image_",
                        "%car1%fix": "sensor_msgs::msg::dds_::NavSatFix_",
                        "%car1%odom": "nav_msgs::msg::dds_::Odometry_"}
        eids = [m.group(4) for m in parsed]
        assert len(set(eids)) == len(eids), "entity ids are unique within the node"
    finally:
        svc.close()
    assert tokens.wait(lambda a: not a), f"tokens left after close: {sorted(tokens.alive)}"
    tokens.close()


def test_liveliness_key_format():
    key = ros2.liveliness_key(0, "abc123", 0, 11, "MP", "talker", topic="/chatter", msgtype=ros2.POSE_COV)
    assert key.startswith("@ros2_lv/0/abc123/0/11/MP/%/%/talker/%chatter/geometry_msgs::msg::dds_::"
                          "PoseWithCovarianceStamped_/RIHS01_")
    assert key.endswith("/::,10:,:,:,,")
    assert ros2.liveliness_key(3, "z", 0, 0, "NN", "n", namespace="/ns/a") == "@ros2_lv/3/z/0/0/NN/%/%ns%a/n"
    assert ros2.node_name("svc-0") == "pureacl_svc_0"
