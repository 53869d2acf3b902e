"""Python classes of marus's iiwa_msgs definitions (drivers/msg/iiwa_msgs), generated with genpy at test
time, so the rospy stand-ins speak exactly the definitions the Rust driver was built from; the standard
packages (std_msgs, geometry_msgs, sensor_msgs, tf2_msgs) are Debian's, i.e. upstream ROS.

import iiwa_msgs_py; iiwa_msgs_py.install(out_dir)  ->  `import iiwa_msgs.msg, iiwa_msgs.srv` works.
"""
import os
import sys

import genpy.generate_initpy
import genpy.generator

MSG_ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "msg"))


def install(out_dir):
    """Generates iiwa_msgs into out_dir/iiwa_msgs and puts out_dir first on sys.path."""
    search_path = {
        pkg: [os.path.join(MSG_ROOT, pkg, "msg")]
        for pkg in ("std_msgs", "geometry_msgs", "sensor_msgs", "tf2_msgs", "iiwa_msgs")
    }
    package_dir = os.path.join(out_dir, "iiwa_msgs")
    for kind, generator, ext in (("msg", genpy.generator.MsgGenerator(), ".msg"), ("srv", genpy.generator.SrvGenerator(), ".srv")):
        source_dir = os.path.join(MSG_ROOT, "iiwa_msgs", kind)
        files = sorted(os.path.join(source_dir, f) for f in os.listdir(source_dir) if f.endswith(ext))
        target = os.path.join(package_dir, kind)
        os.makedirs(target, exist_ok=True)
        rc = generator.generate_messages("iiwa_msgs", files, target, search_path)
        if rc:
            raise RuntimeError("genpy failed on iiwa_msgs/%s (rc %s)" % (kind, rc))
        genpy.generate_initpy.write_modules(target)
    with open(os.path.join(package_dir, "__init__.py"), "w"):
        pass
    sys.path.insert(0, out_dir)
