//! Build script of marus-drivers: with the `ros` feature, generates the Rust types of the ROS 1 messages
//! and services in `msg/` (`std_msgs`, `geometry_msgs`, `sensor_msgs`, `tf2_msgs`, `iiwa_msgs`) with roslibrust's
//! code generator, into `$OUT_DIR/ros_msgs.rs` (included by `src/ros/msgs.rs`). Without the feature it
//! does nothing.

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    #[cfg(feature = "ros")]
    generate_ros_messages();
}

#[cfg(feature = "ros")]
fn generate_ros_messages() {
    use std::path::PathBuf;

    let manifest_dir =
        PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let msg_root = manifest_dir.join("msg");
    println!("cargo:rerun-if-changed={}", msg_root.display());
    // Only the message folders in this tree: ROS_PACKAGE_PATH of the build machine must not leak in.
    let (source, dependencies) =
        roslibrust_codegen::find_and_generate_ros_messages_without_ros_package_path(vec![msg_root])
            .unwrap_or_else(|error| {
                panic!("cannot generate the ROS message types from drivers/msg: {error}")
            });
    for path in dependencies {
        println!("cargo:rerun-if-changed={}", path.display());
    }
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("ros_msgs.rs");
    std::fs::write(&out, source.to_string())
        .unwrap_or_else(|error| panic!("cannot write {}: {error}", out.display()));
}
