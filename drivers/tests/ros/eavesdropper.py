#!/usr/bin/python3
"""A node that only listens to a topic, as `rostopic echo` does: a subscriber that is not the robot.

Usage: eavesdropper.py TOPIC. Prints READY once subscribed; counts what it receives (`count` on stdin
prints `COUNT n`); `quit` ends it.
"""
import sys
import threading

import rospy
from geometry_msgs.msg import PoseStamped

received = [0]
lock = threading.Lock()


def on_message(_msg):
    with lock:
        received[0] += 1


rospy.init_node("eavesdropper", anonymous=True, disable_signals=True)
rospy.Subscriber(sys.argv[1], PoseStamped, on_message, queue_size=100)
print("READY", flush=True)
for line in sys.stdin:
    word = line.strip()
    if word == "count":
        with lock:
            print(f"COUNT {received[0]}", flush=True)
    elif word == "quit":
        break
rospy.signal_shutdown("done")
