//! The Azure Kinect through the Azure Kinect ROS driver, as an [`RgbdCamera`].
//!
//! ```text
//!   rgb/image_raw (bgra8) ------------.
//!   depth_to_rgb/image_raw (16UC1 mm) -+-> pairing by stamp (FramePairer) -> RgbdFrame (rgb, depth, ir)
//!   ir/image_raw (mono16, depth cam) --'        IR re-projected into colour (IrRegistrar) when needed
//!   rgb/camera_info  -> intrinsics()     ir/camera_info + /tf_static (depth_camera_link -> rgb_camera_link)
//! ```
//!
//! Decoding runs on the node's runtime as images arrive; pairing and IR registration run in `poll`, on the
//! caller's thread, only for the frame that is returned. A malformed image is dropped and reported once
//! by the next `poll` as [`DeviceError::Protocol`]; the stream goes on. Messages a full subscriber queue
//! dropped (the decoder fell behind) are counted, not reported: a ROS subscriber queue drops its oldest
//! messages by design, and the camera only ever wants the newest frame.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use image::RgbImage;
use marus_pipeline::CameraIntrinsics;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use roslibrust::RosMessageType;
use roslibrust::ros1::Subscriber;

use super::config::{IrRegistration, RosKinectConfig};
use super::images::{decode_depth_mm, decode_ir, decode_rgb, intrinsics_from_camera_info};
use super::msgs::{sensor_msgs, tf2_msgs};
use super::node::{RosNode, protocol};
use super::pairing::FramePairer;
use super::register::{IrRegistrar, depth_from_rgb_from_tf};
use super::time::{StampMapper, ros_time_ns, wall_clock_unix_s};
use crate::device::{Clock, DepthImage, DeviceError, IrImage, RgbdCamera, RgbdFrame, Stamped};

/// A colour image with its receipt times (system clock, wall clock).
#[derive(Debug)]
struct ColourArrival {
    image: RgbImage,
    receipt_s: f64,
    receipt_wall_s: f64,
}

#[derive(Debug)]
struct KinectShared {
    pairer: FramePairer<ColourArrival, DepthImage, IrImage>,
    rgb_camera: Option<CameraIntrinsics>,
    ir_camera: Option<CameraIntrinsics>,
    depth_from_rgb: Option<Isometry3<f64>>,
    /// Size of the newest IR image.
    ir_size: Option<(u32, u32)>,
    unreported_error: Option<String>,
    rejected: u64,
    /// Messages the subscriber queues dropped because decoding fell behind.
    lagged: u64,
}

fn lock(shared: &Mutex<KinectShared>) -> MutexGuard<'_, KinectShared> {
    shared.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The Kinect driver (see the module doc).
pub struct RosKinect {
    name: String,
    config: RosKinectConfig,
    clock: Arc<dyn Clock>,
    shared: Arc<Mutex<KinectShared>>,
    stamps: StampMapper,
    registrar: Option<IrRegistrar>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    // Declared last: dropped after the tasks are aborted.
    node: RosNode,
}

impl RosKinect {
    /// Subscribes to the driver's topics and waits for the colour calibration and the IR size (from
    /// `ir/camera_info` or the first IR image); when IR needs re-projection, also for the IR calibration
    /// and the depth-to-colour transform.
    pub fn connect(config: RosKinectConfig, clock: Arc<dyn Clock>) -> Result<Self, DeviceError> {
        let name = format!("kinect ({})", config.resolve(&config.rgb_topic));
        config.validate().map_err(|e| protocol(&name, e.to_string()))?;
        let node = RosNode::connect(
            &name,
            &config.master_uri,
            &config.node_name,
            config.connect_timeout_s,
        )?;
        let tolerance_ns = (config.pairing_tolerance_s * 1e9).round() as i64;
        let depth_from_rgb = config.depth_from_rgb.as_ref().map(|t| {
            let [x, y, z, w] = t.rotation_xyzw;
            Isometry3::from_parts(
                Translation3::new(t.translation_mm[0], t.translation_mm[1], t.translation_mm[2]),
                UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
            )
        });
        let shared = Arc::new(Mutex::new(KinectShared {
            pairer: FramePairer::new(config.queue_frames, tolerance_ns),
            rgb_camera: None,
            ir_camera: None,
            depth_from_rgb,
            ir_size: None,
            unreported_error: None,
            rejected: 0,
            lagged: 0,
        }));
        let mut camera = Self {
            name,
            stamps: StampMapper::new(config.time_source),
            config,
            clock,
            shared,
            registrar: None,
            tasks: Vec::new(),
            node,
        };
        camera.spawn_listeners()?;
        camera.wait_for_calibration()?;
        Ok(camera)
    }

    /// Spawns a task that decodes every message of `topic` with `handle` (under the lock).
    fn listen<T: RosMessageType>(
        &mut self,
        topic: &str,
        queue_size: usize,
        handle: impl Fn(&mut KinectShared, T, f64, f64) -> Result<(), String> + Send + 'static,
    ) -> Result<(), DeviceError> {
        let mut subscriber: Subscriber<T> = self.node.subscribe(topic, queue_size)?;
        let (shared, clock, topic) = (self.shared.clone(), self.clock.clone(), topic.to_string());
        self.tasks.push(self.node.spawn(async move {
            while let Some(received) = subscriber.next().await {
                let (receipt_s, receipt_wall_s) = (clock.now_s(), wall_clock_unix_s());
                let mut s = lock(&shared);
                let outcome = match received {
                    Ok(message) => handle(&mut s, message, receipt_s, receipt_wall_s),
                    Err(e) => {
                        let e = e.to_string();
                        match messages_skipped_by_lag(&e) {
                            Some(n) => {
                                s.lagged += n;
                                Ok(())
                            }
                            None => Err(e),
                        }
                    }
                };
                if let Err(e) = outcome {
                    s.rejected += 1;
                    s.unreported_error = Some(format!("{topic}: {e}"));
                }
            }
        }));
        Ok(())
    }

    fn spawn_listeners(&mut self) -> Result<(), DeviceError> {
        let c = self.config.clone();
        self.listen::<sensor_msgs::Image>(&c.resolve(&c.rgb_topic), 2, |s, m, receipt_s, receipt_wall_s| {
            let image = decode_rgb(&m).map_err(|e| e.to_string())?;
            let stamp = ros_time_ns(m.header.stamp.secs, m.header.stamp.nsecs);
            s.pairer.push_colour(
                stamp,
                ColourArrival {
                    image,
                    receipt_s,
                    receipt_wall_s,
                },
            );
            Ok(())
        })?;
        self.listen::<sensor_msgs::Image>(&c.resolve(&c.depth_topic), 2, |s, m, _, _| {
            let depth = decode_depth_mm(&m).map_err(|e| e.to_string())?;
            s.pairer
                .push_depth(ros_time_ns(m.header.stamp.secs, m.header.stamp.nsecs), depth);
            Ok(())
        })?;
        self.listen::<sensor_msgs::Image>(&c.resolve(&c.ir_topic), 2, |s, m, _, _| {
            let ir = decode_ir(&m).map_err(|e| e.to_string())?;
            s.ir_size = Some((ir.width(), ir.height()));
            s.pairer
                .push_ir(ros_time_ns(m.header.stamp.secs, m.header.stamp.nsecs), ir);
            Ok(())
        })?;
        self.listen::<sensor_msgs::CameraInfo>(&c.resolve(&c.rgb_info_topic), 1, |s, m, _, _| {
            s.rgb_camera = Some(intrinsics_from_camera_info(&m).map_err(|e| e.to_string())?);
            Ok(())
        })?;
        self.listen::<sensor_msgs::CameraInfo>(&c.resolve(&c.ir_info_topic), 1, |s, m, _, _| {
            s.ir_camera = Some(intrinsics_from_camera_info(&m).map_err(|e| e.to_string())?);
            Ok(())
        })?;
        if c.depth_from_rgb.is_none() {
            let (depth_frame, rgb_frame) = (c.frame(&c.depth_frame), c.frame(&c.rgb_frame));
            self.listen::<tf2_msgs::TFMessage>(&c.resolve(&c.tf_static_topic), 8, move |s, m, _, _| {
                if let Some(t) = depth_from_rgb_from_tf(&m, &depth_frame, &rgb_frame) {
                    s.depth_from_rgb = Some(t);
                }
                Ok(())
            })?;
        }
        Ok(())
    }

    /// Whether IR of this size must be re-projected into the colour geometry.
    fn needs_registration(&self, ir_size: (u32, u32), rgb: &CameraIntrinsics) -> Result<bool, DeviceError> {
        let same_size = ir_size == (rgb.width, rgb.height);
        match self.config.ir_registration {
            IrRegistration::Reproject => Ok(true),
            IrRegistration::Auto => Ok(!same_size),
            IrRegistration::Registered if same_size => Ok(false),
            IrRegistration::Registered => Err(protocol(
                &self.name,
                format!(
                    "ir_registration = \"registered\" but IR is {}x{} and colour {}x{}",
                    ir_size.0, ir_size.1, rgb.width, rgb.height
                ),
            )),
        }
    }

    fn wait_for_calibration(&mut self) -> Result<(), DeviceError> {
        let deadline = Instant::now() + Duration::from_secs_f64(self.config.connect_timeout_s);
        loop {
            let (rgb, ir_camera, ir_size, depth_from_rgb) = {
                let s = lock(&self.shared);
                // The IR size is known from its camera info (the driver latches it) or the first image.
                let ir_size = s
                    .ir_size
                    .or_else(|| s.ir_camera.as_ref().map(|c| (c.width, c.height)));
                (
                    s.rgb_camera.clone(),
                    s.ir_camera.clone(),
                    ir_size,
                    s.depth_from_rgb,
                )
            };
            let mut missing = Vec::new();
            match (&rgb, ir_size) {
                (Some(rgb), Some(ir_size)) => {
                    if self.needs_registration(ir_size, rgb)? {
                        match (&ir_camera, depth_from_rgb) {
                            (Some(ir_camera), Some(depth_from_rgb)) => {
                                self.registrar = Some(IrRegistrar::new(
                                    rgb,
                                    ir_camera,
                                    depth_from_rgb,
                                    self.config.hole_fill_radius_px,
                                ));
                                return Ok(());
                            }
                            (ir_camera, depth_from_rgb) => {
                                if ir_camera.is_none() {
                                    missing.push(self.config.resolve(&self.config.ir_info_topic));
                                }
                                if depth_from_rgb.is_none() {
                                    missing.push(format!(
                                        "{} -> {} on {}",
                                        self.config.frame(&self.config.depth_frame),
                                        self.config.frame(&self.config.rgb_frame),
                                        self.config.resolve(&self.config.tf_static_topic)
                                    ));
                                }
                            }
                        }
                    } else {
                        return Ok(());
                    }
                }
                (rgb, ir_size) => {
                    if rgb.is_none() {
                        missing.push(self.config.resolve(&self.config.rgb_info_topic));
                    }
                    if ir_size.is_none() {
                        missing.push(format!(
                            "{} or {}",
                            self.config.resolve(&self.config.ir_info_topic),
                            self.config.resolve(&self.config.ir_topic)
                        ));
                    }
                }
            }
            if Instant::now() >= deadline {
                let reported = lock(&self.shared).unreported_error.take();
                return Err(DeviceError::Disconnected {
                    device: self.name.clone(),
                    reason: format!(
                        "nothing within {:.1} s on {}{}",
                        self.config.connect_timeout_s,
                        missing.join(", "),
                        reported
                            .map(|e| format!(" (last error: {e})"))
                            .unwrap_or_default()
                    ),
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Images dropped as malformed since the start.
    pub fn rejected_images(&self) -> u64 {
        lock(&self.shared).rejected
    }

    /// Messages the subscriber queues dropped since the start because decoding fell behind.
    pub fn lagged_messages(&self) -> u64 {
        lock(&self.shared).lagged
    }

    /// Colour frames dropped because a newer complete frame was taken, and images whose partners never came.
    pub fn dropped_frames(&self) -> (u64, u64) {
        let s = lock(&self.shared);
        (s.pairer.superseded(), s.pairer.overflowed())
    }
}

/// How many messages a subscriber's full queue dropped, from roslibrust's `SubscriberError::Lagged`
/// (which roslibrust does not export, so it is recognised by its message), or `None` for any other error.
fn messages_skipped_by_lag(error: &str) -> Option<u64> {
    error
        .strip_prefix("you are too slow, ")?
        .strip_suffix(" messages were skipped")?
        .parse()
        .ok()
}

impl RgbdCamera for RosKinect {
    fn name(&self) -> &str {
        &self.name
    }

    fn intrinsics(&mut self) -> Result<CameraIntrinsics, DeviceError> {
        lock(&self.shared)
            .rgb_camera
            .clone()
            .ok_or_else(|| protocol(&self.name, "no colour camera info received"))
    }

    fn poll(&mut self) -> Result<Option<Stamped<RgbdFrame>>, DeviceError> {
        let (frame, rgb_camera) = {
            let mut s = lock(&self.shared);
            if let Some(error) = s.unreported_error.take() {
                return Err(protocol(&self.name, error));
            }
            (s.pairer.take_newest(), s.rgb_camera.clone())
        };
        let Some(frame) = frame else {
            return Ok(None);
        };
        let rgb_camera = rgb_camera.ok_or_else(|| protocol(&self.name, "no colour camera info received"))?;
        let colour = frame.colour;
        let size = (colour.image.width(), colour.image.height());
        if size != (rgb_camera.width, rgb_camera.height)
            || (frame.depth.width(), frame.depth.height()) != size
        {
            return Err(protocol(
                &self.name,
                format!(
                    "colour {}x{}, depth {}x{}, camera info {}x{}: depth_to_rgb must have the colour size",
                    size.0,
                    size.1,
                    frame.depth.width(),
                    frame.depth.height(),
                    rgb_camera.width,
                    rgb_camera.height
                ),
            ));
        }
        let ir = if self.needs_registration((frame.ir.width(), frame.ir.height()), &rgb_camera)? {
            let registrar = self.registrar.as_ref().ok_or_else(|| {
                protocol(
                    &self.name,
                    "IR must be re-projected, but the IR calibration or the depth->rgb transform is missing",
                )
            })?;
            registrar
                .register(&frame.depth, &frame.ir)
                .map_err(|e| protocol(&self.name, e))?
        } else {
            frame.ir
        };
        let time_s = self.stamps.to_system_s(
            frame.stamp_ns as f64 * 1e-9,
            colour.receipt_s,
            colour.receipt_wall_s,
        );
        Ok(Some(Stamped::new(
            time_s,
            RgbdFrame {
                rgb: colour.image,
                depth: frame.depth,
                ir,
            },
        )))
    }
}

impl Drop for RosKinect {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::messages_skipped_by_lag;

    #[test]
    fn a_lagged_subscriber_is_a_count_of_dropped_messages_not_an_error() {
        assert_eq!(
            messages_skipped_by_lag("you are too slow, 1 messages were skipped"),
            Some(1)
        );
        assert_eq!(
            messages_skipped_by_lag("you are too slow, 37 messages were skipped"),
            Some(37)
        );
        assert_eq!(
            messages_skipped_by_lag("serde_rosmsg Error: unexpected end of input"),
            None
        );
        assert_eq!(
            messages_skipped_by_lag("you are too slow, many messages were skipped"),
            None
        );
    }
}
