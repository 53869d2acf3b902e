#!/usr/bin/python3
"""A rospy stand-in for the Azure Kinect ROS driver, for the driver's peer tests.

Publishes recorded frames (raw files written by the Rust test, see `--frames-dir/manifest.json`) on the
driver's topics with its encodings and stamping: `rgb/image_raw` (bgra8, colour exposure stamp),
`depth_to_rgb/image_raw` (16UC1 mm) and `ir/image_raw` (mono16), both with the depth exposure stamp,
`rgb/camera_info` and `ir/camera_info` (rational_polynomial, D = k1 k2 p1 p2 k3 k4 k5 k6; republished
with every frame, as the driver does) and the latched `/tf_static` link depth_camera_link -> rgb_camera_link.

Commands on stdin: `publish I OFFSET_MS` (frame I; depth and IR stamped OFFSET_MS after colour; prints
`PUBLISHED I STAMP_NS`), `quit`. Prints `READY` once its topics are advertised.
"""
import argparse
import json
import os
import sys
import time

import rospy
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, Image
from tf2_msgs.msg import TFMessage

parser = argparse.ArgumentParser()
parser.add_argument("--frames-dir", required=True)
parser.add_argument("--namespace", default="/")
args = parser.parse_args()

with open(os.path.join(args.frames_dir, "manifest.json")) as f:
    manifest = json.load(f)

ns = args.namespace.rstrip("/")
rospy.init_node("azure_kinect_standin", disable_signals=True)
rgb_pub = rospy.Publisher(ns + "/rgb/image_raw", Image, queue_size=2)
depth_pub = rospy.Publisher(ns + "/depth_to_rgb/image_raw", Image, queue_size=2)
ir_pub = rospy.Publisher(ns + "/ir/image_raw", Image, queue_size=2)
rgb_info_pub = rospy.Publisher(ns + "/rgb/camera_info", CameraInfo, queue_size=1, latch=True)
ir_info_pub = rospy.Publisher(ns + "/ir/camera_info", CameraInfo, queue_size=1, latch=True)
tf_pub = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)


def camera_info(spec, stamp, frame_id):
    m = CameraInfo()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.width, m.height = spec["width"], spec["height"]
    m.distortion_model = spec["distortion_model"]
    m.D = spec["D"]
    m.K = spec["K"]
    m.R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    fx, cx, fy, cy = spec["K"][0], spec["K"][2], spec["K"][4], spec["K"][5]
    m.P = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return m


def image(path, width, height, encoding, bytes_per_pixel, stamp, frame_id):
    m = Image()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.width, m.height = width, height
    m.encoding = encoding
    m.is_bigendian = 0
    m.step = width * bytes_per_pixel
    with open(os.path.join(args.frames_dir, path), "rb") as f:
        m.data = f.read()
    return m


now = rospy.Time.now()
rgb_info_pub.publish(camera_info(manifest["rgb_info"], now, "rgb_camera_link"))
if manifest.get("ir_info"):
    ir_info_pub.publish(camera_info(manifest["ir_info"], now, "depth_camera_link"))
if manifest.get("depth_from_rgb"):
    t = TransformStamped()
    t.header.stamp = now
    t.header.frame_id = "depth_camera_link"
    t.child_frame_id = "rgb_camera_link"
    d = manifest["depth_from_rgb"]
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = d["translation_m"]
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = d["rotation_xyzw"]
    tf_pub.publish(TFMessage(transforms=[t]))

time.sleep(0.2)
print("READY", flush=True)

width, height = manifest["rgb"]["width"], manifest["rgb"]["height"]
ir_width, ir_height = manifest["ir_size"]
for line in sys.stdin:
    words = line.split()
    if not words:
        continue
    if words[0] == "quit":
        break
    if words[0] == "publish":
        index, offset_ms = int(words[1]), float(words[2])
        frame = manifest["frames"][index]
        colour_stamp = rospy.Time.now()
        depth_stamp = colour_stamp + rospy.Duration.from_sec(offset_ms / 1000.0)
        rgb_pub.publish(image(frame["rgb"], width, height, "bgra8", 4, colour_stamp, "rgb_camera_link"))
        depth_pub.publish(image(frame["depth"], width, height, "16UC1", 2, depth_stamp, "rgb_camera_link"))
        ir_pub.publish(image(frame["ir"], ir_width, ir_height, "mono16", 2, depth_stamp, "depth_camera_link"))
        rgb_info_pub.publish(camera_info(manifest["rgb_info"], colour_stamp, "rgb_camera_link"))
        print("PUBLISHED %d %d" % (index, colour_stamp.to_nsec()), flush=True)
rospy.signal_shutdown("quit")
