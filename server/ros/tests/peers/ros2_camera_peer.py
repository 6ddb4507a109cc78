"""A ROS 2 RGB-D camera and a camera reader over Eclipse Cyclone DDS (PyPI `cyclonedds`), with
the sensor_msgs / tf2_msgs types written from their ROS 2 definitions and no NOIR code.

`publish`: publishes a 4x3 test pattern as a RealSense driver would (colour bgr8 with row
padding, depth 16UC1 in mm with holes, CameraInfo, the optical frame on latched /tf_static),
ten times a second until stdin closes.

`read`: waits for one colour image, depth image and CameraInfo (and a /tf_static transform) from
NOIR's publisher and prints what it read as one JSON line.
"""

import argparse
import hashlib
import json
import select
import sys
import time
from dataclasses import dataclass, field

from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_types import *  # noqa: F403 (Header, Time, QoS, valid)


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: uint32 = 0
    y_offset: uint32 = 0
    height: uint32 = 0
    width: uint32 = 0
    do_rectify: bool = False


@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped]


W, H = 4, 3
K = [500.0, 0.0, 1.5, 0.0, 510.0, 1.0, 0.0, 0.0, 1.0]


def pattern():
    """The colour pattern in RGB, and the depth pattern in mm (0: none)."""
    rgb = [((x * 40 + 10) % 256, (y * 70 + 20) % 256, (x * y * 13 + 30) % 256)
           for y in range(H) for x in range(W)]
    depth = [0 if (x, y) == (3, 0) else 700 + 10 * x + 100 * y for y in range(H) for x in range(W)]
    return rgb, depth


def publish(dp, a):
    img_w = DataWriter(dp, Topic(dp, "rt" + a.image, Image, qos=BEST_EFFORT_QOS), qos=BEST_EFFORT_QOS)
    dep_w = DataWriter(dp, Topic(dp, "rt" + a.depth, Image, qos=BEST_EFFORT_QOS), qos=BEST_EFFORT_QOS)
    info_w = DataWriter(dp, Topic(dp, "rt" + a.info, CameraInfo, qos=BEST_EFFORT_QOS),
                        qos=BEST_EFFORT_QOS)
    tf_w = DataWriter(dp, Topic(dp, "rt/tf_static", TFMessage, qos=LATCHED_QOS), qos=LATCHED_QOS)
    rgb, depth = pattern()
    step = W * 3 + 4  # bgr8 rows padded by 4 bytes, as some drivers align them
    bgr = []
    for y in range(H):
        for x in range(W):
            r, g, b = rgb[y * W + x]
            bgr += [b, g, r]
        bgr += [0xEE] * 4
    dbytes = []
    for mm in depth:
        dbytes += list(mm.to_bytes(2, "little"))
    tf_w.write(TFMessage([TransformStamped(Header(now(), "panda_link0"), "camera_color_optical_frame",
                                           Transform(Vector3(0.1, 0.2, 0.9),
                                                     Quaternion(1.0, 0.0, 0.0, 0.0)))]))
    print(json.dumps({"event": "ready"}), flush=True)
    while True:
        r, _, _ = select.select([sys.stdin], [], [], 0.1)
        if r and not sys.stdin.readline():
            return
        h = Header(now(), "camera_color_optical_frame")
        info_w.write(CameraInfo(h, H, W, "plumb_bob", [0.0] * 5, K,
                                [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0] * 12, 0, 0,
                                RegionOfInterest()))
        dep_w.write(Image(h, H, W, "16UC1", 0, W * 2, dbytes))
        img_w.write(Image(h, H, W, "bgr8", 0, step, bgr))


def read(dp, a):
    img_r = DataReader(dp, Topic(dp, "rt" + a.image, Image, qos=BEST_EFFORT_QOS), qos=BEST_EFFORT_QOS)
    dep_r = DataReader(dp, Topic(dp, "rt" + a.depth, Image, qos=BEST_EFFORT_QOS), qos=BEST_EFFORT_QOS)
    info_r = DataReader(dp, Topic(dp, "rt" + a.info, CameraInfo, qos=BEST_EFFORT_QOS),
                        qos=BEST_EFFORT_QOS)
    tf_r = DataReader(dp, Topic(dp, "rt/tf_static", TFMessage, qos=LATCHED_QOS), qos=LATCHED_QOS)
    got = {}
    print(json.dumps({"event": "ready"}), flush=True)
    t0 = time.monotonic()
    while len(got) < 4 and time.monotonic() - t0 < a.timeout_s:
        for s in valid(img_r, 5):
            got["image"] = {"width": s.width, "height": s.height, "encoding": s.encoding,
                            "step": s.step, "frame_id": s.header.frame_id,
                            "sha256": hashlib.sha256(bytes(s.data)).hexdigest()}
        for s in valid(dep_r, 5):
            got["depth"] = {"encoding": s.encoding, "step": s.step,
                            "mm": [int.from_bytes(bytes(s.data[i:i + 2]), "little")
                                   for i in range(0, len(s.data), 2)][:8]}
        for s in valid(info_r, 5):
            got["info"] = {"k": list(s.k), "width": s.width, "height": s.height,
                           "distortion_model": s.distortion_model}
        for s in valid(tf_r, 5):
            t = s.transforms[0]
            got["tf"] = {"parent": t.header.frame_id, "child": t.child_frame_id,
                         "translation": [t.transform.translation.x, t.transform.translation.y,
                                         t.transform.translation.z]}
        time.sleep(0.01)
    print(json.dumps(got), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["publish", "read"])
    ap.add_argument("--image", default="/camera/color/image_raw")
    ap.add_argument("--depth", default="/camera/aligned_depth_to_color/image_raw")
    ap.add_argument("--info", default="/camera/color/camera_info")
    ap.add_argument("--timeout-s", type=float, default=20.0)
    a = ap.parse_args()
    dp = DomainParticipant(0)
    if a.mode == "publish":
        publish(dp, a)
    else:
        read(dp, a)


if __name__ == "__main__":
    main()
