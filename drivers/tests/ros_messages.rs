//! The ROS message types generated from `drivers/msg` have the MD5 sums of the real robot's and camera's
//! messages, so a real `iiwa_stack` / Azure Kinect driver accepts our connections. The expected sums were
//! computed with genmsg from `iiwa_stack`'s own `iiwa_msgs` (IFL-CAMP/`iiwa_stack`, master) and from ROS's
//! `std_msgs`, `geometry_msgs`, `sensor_msgs`, `tf2_msgs` (Debian's python3-*-msgs); the peer tests
//! check the same against live rospy nodes.

#![cfg(feature = "ros")]

use marus_drivers::ros::msgs::{geometry_msgs, iiwa_msgs, sensor_msgs, std_msgs, tf2_msgs};
use roslibrust::{RosMessageType, RosServiceType};

fn md5<T: RosMessageType>() -> (&'static str, &'static str) {
    (T::DESCRIPTION.ros_type_name, T::DESCRIPTION.md5sum)
}

#[test]
fn message_md5_sums_match_upstream() {
    let expected = [
        ("std_msgs/Header", "2176decaecbce78abc3b96ef049fabed"),
        ("geometry_msgs/Point", "4a842b65f413084dc2b10fb484ea7f17"),
        ("geometry_msgs/Quaternion", "a779879fadf0160734f906b8c19c7004"),
        ("geometry_msgs/Pose", "e45d45a5a1ce597b249e23fb30fc871f"),
        ("geometry_msgs/PoseStamped", "d3812c3cbc69362b77dc0b19b345f8f5"),
        ("geometry_msgs/Vector3", "4a842b65f413084dc2b10fb484ea7f17"),
        ("geometry_msgs/Wrench", "4f539cf138b23283b520fd271b567936"),
        ("geometry_msgs/Twist", "9f195f881246fdfa2798d1d3eebca84a"),
        ("geometry_msgs/Transform", "ac9eff44abf714214112b05d54a3cf9b"),
        (
            "geometry_msgs/TransformStamped",
            "b5764a33bfeb3588febc2682852579b0",
        ),
        ("sensor_msgs/Image", "060021388200f6f0f447d0fcd9c64743"),
        ("sensor_msgs/CameraInfo", "c9a58c1b0b154e0e6da7578cb991d214"),
        ("sensor_msgs/RegionOfInterest", "bdb633039d588fcccb441a4d43ccfe09"),
        ("tf2_msgs/TFMessage", "94810edda583a504dfda3829e70d7eec"),
        ("iiwa_msgs/CartesianPose", "92a9835b358c99d9efbecb11c25db23d"),
        ("iiwa_msgs/CartesianWrench", "b710d3269f35c0e4079ef3ef88f25c6c"),
        ("iiwa_msgs/CartesianQuantity", "f3c35c90d64b9eb27dd8deddce8e5470"),
        (
            "iiwa_msgs/CartesianControlModeLimits",
            "36b3a99aeab262cf60ecef9129ccb529",
        ),
        (
            "iiwa_msgs/CartesianImpedanceControlMode",
            "7c03442e16efac806b59fb2795f102eb",
        ),
        (
            "iiwa_msgs/DesiredForceControlMode",
            "da11717a4c7e94e66d2e956ead0bf6f3",
        ),
        (
            "iiwa_msgs/JointImpedanceControlMode",
            "c2267019473eba8c0a4619b649192c0d",
        ),
        ("iiwa_msgs/JointQuantity", "b9f90cf50b6e4af396f731df7da11689"),
        (
            "iiwa_msgs/RedundancyInformation",
            "890d08bd36db91494028e6c2e0f4ecc2",
        ),
        (
            "iiwa_msgs/SinePatternControlMode",
            "e72785e47bec423cb99a63dd32ae2a54",
        ),
        ("iiwa_msgs/ControlMode", "fbf6f4c74f01882c27df4152be6af2d9"),
        ("iiwa_msgs/DOF", "c1a133d87080cb4a84e23090e4a06363"),
    ];
    let generated = [
        md5::<std_msgs::Header>(),
        md5::<geometry_msgs::Point>(),
        md5::<geometry_msgs::Quaternion>(),
        md5::<geometry_msgs::Pose>(),
        md5::<geometry_msgs::PoseStamped>(),
        md5::<geometry_msgs::Vector3>(),
        md5::<geometry_msgs::Wrench>(),
        md5::<geometry_msgs::Twist>(),
        md5::<geometry_msgs::Transform>(),
        md5::<geometry_msgs::TransformStamped>(),
        md5::<sensor_msgs::Image>(),
        md5::<sensor_msgs::CameraInfo>(),
        md5::<sensor_msgs::RegionOfInterest>(),
        md5::<tf2_msgs::TFMessage>(),
        md5::<iiwa_msgs::CartesianPose>(),
        md5::<iiwa_msgs::CartesianWrench>(),
        md5::<iiwa_msgs::CartesianQuantity>(),
        md5::<iiwa_msgs::CartesianControlModeLimits>(),
        md5::<iiwa_msgs::CartesianImpedanceControlMode>(),
        md5::<iiwa_msgs::DesiredForceControlMode>(),
        md5::<iiwa_msgs::JointImpedanceControlMode>(),
        md5::<iiwa_msgs::JointQuantity>(),
        md5::<iiwa_msgs::RedundancyInformation>(),
        md5::<iiwa_msgs::SinePatternControlMode>(),
        md5::<iiwa_msgs::ControlMode>(),
        md5::<iiwa_msgs::DOF>(),
    ];
    assert_eq!(generated.as_slice(), expected.as_slice());
}

#[test]
fn service_md5_sums_match_upstream() {
    assert_eq!(
        iiwa_msgs::ConfigureControlMode::MD5SUM,
        "680a54772ae74cfe325dd171700c3d78"
    );
    assert_eq!(
        iiwa_msgs::SetSmartServoJointSpeedLimits::MD5SUM,
        "960e33fb145e93219db644650cd367e4"
    );
    assert_eq!(
        iiwa_msgs::SetSmartServoLinSpeedLimits::MD5SUM,
        "ba27ded3da7c7c0e58e5316ff3ba3f60"
    );
    assert_eq!(iiwa_msgs::ControlMode::DESIRED_FORCE, 3);
    assert_eq!(iiwa_msgs::DOF::Z, 3);
}
