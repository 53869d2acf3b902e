#!/usr/bin/python3
"""A rospy stand-in for iiwa_stack's ROSSmartServo application, for the driver's peer tests.

It plays the robot on a real ROS 1 master with iiwa_stack's topic and service names and message types,
and behaves as iiwa_stack's robot-side Java application does (iiwa_stack master, iiwa_ros_java):
- /NS/command/CartesianPose (geometry_msgs/PoseStamped, metres) is a SmartServo motion: the endpoint moves
  toward the newest setpoint (iiwaSubscriber keeps only the latest message; ROSSmartServo hands it to the
  SmartServo runtime's setDestination). SmartServo is a joint-space motion whose speed only the relative
  joint velocity bounds (SpeedLimits.applySpeedLimits: setJointVelocityRel); without the robot's
  kinematics, the stand-in moves its endpoint at joint_relative_velocity x --full-speed-m-s.
- /NS/command/CartesianPoseLin is a SmartServoLIN motion, the only one /NS/configuration/setSmartServoLinLimits
  limits (setMaxTranslationVelocity / setMaxOrientationVelocity; defaults 1 m/s, 0.5 rad/s). Switching
  between the two motion types restarts the motion (ControlModeHandler.switchToSmartServoLIN /
  switchToSmartServo).
- /NS/configuration/ConfigureControlMode, validated as ControlModeHandler does. A change of control-mode
  class (position <-> an impedance mode) restarts the motion (changeSmartServoControlMode -> switchMotion):
  the old motion is stopped, the new one starts at the measured pose, its destination is dropped, and
  setpoints arriving during the switch (--switch-ms) wait; only the newest one is applied afterwards. A
  new force in the same mode changes the settings without a restart (changeControlModeSettings).
- /NS/configuration/setSmartServoLimits stores the joint limits (a value <= 0 means KUKA's default) and,
  while SmartServo (not LIN) is active, restarts it the same way; setSmartServoLinLimits likewise restarts
  only an active SmartServoLIN.
- publishes /NS/state/CartesianPose (iiwa_msgs/CartesianPose) and /NS/state/CartesianWrench at --rate-hz;
  in DESIRED_FORCE mode the wrench holds the desired force on the requested axis, times --wrench-sign
  (MessageGenerator copies KUKA's getExternalForceTorque unchanged; its sign convention is not in the
  sources, so tests run both).
- runs as one node, NS/iiwa_subscriber (ROSSmartServo's name for the node receiving the setpoints,
  whose connection the driver waits for);
- records every request and every setpoint with its arrival time;
- with --subscribe-after-s, subscribes to the setpoint topics only that long after READY.

Control over stdin, one command a line: `stop_state`, `resume_state`, `force N` (publish N newtons on the
probe axis, an overload), `clear_force`, `dump` (prints `DUMP {json}`), `quit`. Prints `READY` once its
topics and services are up.
"""
import argparse
import json
import math
import os
import sys
import threading
import time

import iiwa_msgs_py

parser = argparse.ArgumentParser()
parser.add_argument("--gen-dir", required=True)
parser.add_argument("--namespace", default="/iiwa")
parser.add_argument("--rate-hz", type=float, default=100.0)
parser.add_argument("--start", type=float, nargs=3, default=[0.5, 0.0, 0.3], help="start position, m")
parser.add_argument("--full-speed-m-s", type=float, default=1.0,
                    help="endpoint speed of a SmartServo motion at relative joint velocity 1, m/s")
parser.add_argument("--switch-ms", type=float, default=30.0, help="how long a motion restart takes, ms")
parser.add_argument("--wrench-sign", type=float, default=1.0, help="sign of the published wrench")
parser.add_argument("--subscribe-after-s", type=float, default=0.0,
                    help="subscribe to the setpoint topics only this long after READY (a robot application "
                         "started after the driver, or slow to connect)")
args = parser.parse_args()

iiwa_msgs_py.install(args.gen_dir)
# One node, named as ROSSmartServo names the node that receives the setpoints (the real application
# spreads its topics and services over several nodes of the robot's namespace).
os.environ["ROS_NAMESPACE"] = args.namespace

import rospy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from iiwa_msgs.msg import CartesianPose, CartesianWrench  # noqa: E402
from iiwa_msgs.srv import (  # noqa: E402
    ConfigureControlMode,
    ConfigureControlModeResponse,
    SetSmartServoJointSpeedLimits,
    SetSmartServoJointSpeedLimitsResponse,
    SetSmartServoLinSpeedLimits,
    SetSmartServoLinSpeedLimitsResponse,
)

ns = args.namespace.rstrip("/")
# Re-entrant: record() is also called by handlers that hold it.
lock = threading.RLock()
events = []
state = {
    "position": list(args.start),
    # Probe pointing down: 180 degrees about x.
    "orientation": [1.0, 0.0, 0.0, 0.0],
    "target": None,
    # The motion type being executed: "smart_servo" (CartesianPose) or "lin" (CartesianPoseLin).
    "motion": "smart_servo",
    # A motion restart in progress until this time (time.time()); setpoints wait for it.
    "switching_until": 0.0,
    "waiting_setpoint": None,
    "restarts": 0,
    # iiwa_stack's defaults (Configuration.java): relative joint speed 0.5, LIN 1 m/s and 0.5 rad/s.
    "joint_relative_velocity": 0.5,
    "lin_limit_m_s": 1.0,
    "rot_limit_rad_s": 0.5,
    "mode": 0,
    "desired_force": 0.0,
    "dof": 3,
    "publishing": True,
    "stopped_at": None,
    "force_override": None,
    "max_speed_seen_m_s": 0.0,
    "last_state_sent": None,
}


def quantity(q):
    return [q.x, q.y, q.z, q.a, q.b, q.c]


def record(event, **fields):
    fields["event"] = event
    fields["t"] = time.time()
    with lock:
        events.append(fields)


def restart_motion(motion):
    """ControlModeHandler.switchMotion: stop, start a new motion at the measured pose, no destination.
    Called with the lock held."""
    state["motion"] = motion
    state["target"] = None
    state["switching_until"] = time.time() + args.switch_ms / 1000.0
    state["restarts"] += 1


def on_setpoint_of(motion):
    def callback(msg):
        p, o = msg.pose.position, msg.pose.orientation
        record("pose", seq=msg.header.seq, frame_id=msg.header.frame_id, motion=motion,
               stamp=msg.header.stamp.to_sec(), position=[p.x, p.y, p.z], orientation=[o.x, o.y, o.z, o.w])
        with lock:
            if state["motion"] != motion:
                restart_motion(motion)
            target = ([p.x, p.y, p.z], [o.x, o.y, o.z, o.w])
            if time.time() < state["switching_until"]:
                state["waiting_setpoint"] = target
            else:
                state["target"] = target
    return callback


def on_configure(req):
    d, s, l = req.desired_force, req.sine_pattern, req.limits
    record("control_mode", control_mode=req.control_mode,
           desired_force={"cartesian_dof": d.cartesian_dof, "desired_force": d.desired_force,
                          "desired_stiffness": d.desired_stiffness},
           limits={"max_path_deviation": quantity(l.max_path_deviation),
                   "max_control_force": quantity(l.max_control_force),
                   "max_control_force_stop": l.max_control_force_stop,
                   "max_cartesian_velocity": quantity(l.max_cartesian_velocity)},
           sine_amplitude=s.amplitude)
    if req.control_mode not in (0, 1, 2, 3, 4):
        return ConfigureControlModeResponse(success=False, error="unknown control mode %d" % req.control_mode)
    if req.control_mode == 3 and (not 1 <= d.cartesian_dof <= 9 or d.desired_stiffness < 0):
        return ConfigureControlModeResponse(success=False, error="bad DESIRED_FORCE parameters")
    with lock:
        # isSameControlMode: each control mode is its own class (a new DESIRED_FORCE in DESIRED_FORCE only
        # changes the settings).
        if state["mode"] != req.control_mode:
            restart_motion(state["motion"])
            record("restart", reason="control mode %d -> %d" % (state["mode"], req.control_mode))
        state["mode"] = req.control_mode
        state["desired_force"] = d.desired_force if req.control_mode == 3 else 0.0
        state["dof"] = d.cartesian_dof
    return ConfigureControlModeResponse(success=True, error="")


def on_joint_limits(req):
    record("joint_limits", joint_relative_velocity=req.joint_relative_velocity,
           joint_relative_acceleration=req.joint_relative_acceleration,
           override_joint_acceleration=req.override_joint_acceleration)
    with lock:
        # SpeedLimits.applySpeedLimits uses a value only when > 0; otherwise KUKA's default (1.0) applies.
        v = req.joint_relative_velocity
        state["joint_relative_velocity"] = v if v > 0 else 1.0
        if state["motion"] == "smart_servo":
            restart_motion("smart_servo")
            record("restart", reason="setSmartServoLimits")
    return SetSmartServoJointSpeedLimitsResponse(success=True, error="")


def on_lin_limits(req):
    v = req.max_cartesian_velocity
    record("lin_limits", linear=[v.linear.x, v.linear.y, v.linear.z], angular=[v.angular.x, v.angular.y, v.angular.z])
    with lock:
        # Stored for SmartServoLIN only; SmartServo motions ignore them.
        if max(v.linear.x, v.linear.y, v.linear.z) > 0:
            state["lin_limit_m_s"] = min(v.linear.x, v.linear.y, v.linear.z)
        if max(v.angular.x, v.angular.y, v.angular.z) > 0:
            state["rot_limit_rad_s"] = min(v.angular.x, v.angular.y, v.angular.z)
        if state["motion"] == "lin":
            restart_motion("lin")
            record("restart", reason="setSmartServoLinLimits")
    return SetSmartServoLinSpeedLimitsResponse(success=True, error="")


def slerp(a, b, t):
    dot = sum(x * y for x, y in zip(a, b))
    if dot < 0.0:
        b, dot = [-x for x in b], -dot
    if dot > 0.9995:
        q = [x + t * (y - x) for x, y in zip(a, b)]
    else:
        theta = math.acos(dot)
        wa, wb = math.sin((1 - t) * theta) / math.sin(theta), math.sin(t * theta) / math.sin(theta)
        q = [wa * x + wb * y for x, y in zip(a, b)]
    n = math.sqrt(sum(x * x for x in q))
    return [x / n for x in q]


def angle_between(a, b):
    dot = abs(sum(x * y for x, y in zip(a, b)))
    return 2.0 * math.acos(min(1.0, dot))


rospy.init_node("iiwa_subscriber", anonymous=False, disable_signals=True)
pose_pub = rospy.Publisher(ns + "/state/CartesianPose", CartesianPose, queue_size=10)
wrench_pub = rospy.Publisher(ns + "/state/CartesianWrench", CartesianWrench, queue_size=10)


def subscribe_setpoints():
    rospy.Subscriber(ns + "/command/CartesianPose", PoseStamped, on_setpoint_of("smart_servo"), queue_size=100)
    rospy.Subscriber(ns + "/command/CartesianPoseLin", PoseStamped, on_setpoint_of("lin"), queue_size=100)


if args.subscribe_after_s <= 0:
    subscribe_setpoints()
rospy.Service(ns + "/configuration/ConfigureControlMode", ConfigureControlMode, on_configure)
rospy.Service(ns + "/configuration/setSmartServoLimits", SetSmartServoJointSpeedLimits, on_joint_limits)
rospy.Service(ns + "/configuration/setSmartServoLinLimits", SetSmartServoLinSpeedLimits, on_lin_limits)


def control_loop():
    period = 1.0 / args.rate_hz
    seq = 0
    while not rospy.is_shutdown():
        with lock:
            if state["waiting_setpoint"] is not None and time.time() >= state["switching_until"]:
                state["target"], state["waiting_setpoint"] = state["waiting_setpoint"], None
            if state["target"] is not None and time.time() >= state["switching_until"]:
                goal, goal_q = state["target"]
                pos = state["position"]
                delta = [g - p for g, p in zip(goal, pos)]
                dist = math.sqrt(sum(d * d for d in delta))
                if state["motion"] == "lin":
                    speed, rot_speed = state["lin_limit_m_s"], state["rot_limit_rad_s"]
                else:
                    speed = state["joint_relative_velocity"] * args.full_speed_m_s
                    rot_speed = state["joint_relative_velocity"] * 2.0
                step = speed * period
                if dist > 0:
                    f = min(1.0, step / dist)
                    state["position"] = [p + f * d for p, d in zip(pos, delta)]
                    state["max_speed_seen_m_s"] = max(state["max_speed_seen_m_s"], min(dist, step) / period)
                ang = angle_between(state["orientation"], goal_q)
                rot_step = rot_speed * period
                if ang > 0:
                    state["orientation"] = slerp(state["orientation"], goal_q, min(1.0, rot_step / ang))
            publishing = state["publishing"]
            position, orientation = list(state["position"]), list(state["orientation"])
            force = state["force_override"] if state["force_override"] is not None else state["desired_force"]
            dof = state["dof"]
        if publishing:
            now = rospy.Time.now()
            m = CartesianPose()
            m.poseStamped.header.seq = seq
            m.poseStamped.header.stamp = now
            m.poseStamped.header.frame_id = "iiwa_link_0"
            m.poseStamped.pose.position.x, m.poseStamped.pose.position.y, m.poseStamped.pose.position.z = position
            o = m.poseStamped.pose.orientation
            o.x, o.y, o.z, o.w = orientation
            m.redundancy.e1, m.redundancy.status, m.redundancy.turn = 0.0, 2, 0
            w = CartesianWrench()
            w.header.seq = seq
            w.header.stamp = now
            w.header.frame_id = "iiwa_link_ee"
            axis = {1: "x", 2: "y"}.get(dof, "z")
            setattr(w.wrench.force, axis, force * args.wrench_sign)
            pose_pub.publish(m)
            wrench_pub.publish(w)
            seq += 1
            with lock:
                state["last_state_sent"] = time.time()
        time.sleep(period)


threading.Thread(target=control_loop, daemon=True).start()
# Give the master time to register everything before the test connects.
time.sleep(0.2)
print("READY", flush=True)
if args.subscribe_after_s > 0:
    # Counted from READY, which the test waits for, however late a loaded machine prints it.
    later = threading.Timer(args.subscribe_after_s, subscribe_setpoints)
    later.daemon = True
    later.start()

for line in sys.stdin:
    words = line.split()
    if not words:
        continue
    command = words[0]
    with lock:
        if command == "stop_state":
            state["publishing"] = False
            state["stopped_at"] = time.time()
        elif command == "resume_state":
            state["publishing"] = True
        elif command == "force":
            state["force_override"] = float(words[1])
        elif command == "clear_force":
            state["force_override"] = None
        elif command == "dump":
            snapshot = {
                "events": list(events),
                "position": state["position"],
                "orientation": state["orientation"],
                "mode": state["mode"],
                "stopped_at": state["stopped_at"],
                "last_state_sent": state["last_state_sent"],
                "max_speed_seen_m_s": state["max_speed_seen_m_s"],
                "lin_limit_m_s": state["lin_limit_m_s"],
                "joint_relative_velocity": state["joint_relative_velocity"],
                "motion": state["motion"],
                "restarts": state["restarts"],
            }
            print("DUMP " + json.dumps(snapshot), flush=True)
        elif command == "quit":
            break
rospy.signal_shutdown("quit")
