//! `[ultrasound.igtl]` of `SYSTEM.toml`: what the OpenIGTLink sender is (SUPRA, PLUS Server with the pose
//! embedded or as TRANSFORMs), where it listens and how far it is trusted, with the defaults of the real
//! senders, turned into the [`UltrasoundStreamConfig`] the source runs on.

use std::time::Duration;

use nalgebra::Matrix4;
use serde::{Deserialize, Serialize};

use crate::igtl::client::ClientOptions;
use crate::igtl::connection::ReadOptions;
use crate::igtl::ultrasound::{
    DeviceClock, PoseSource, ProbeCalibration, UltrasoundStreamConfig, device_names,
};
use crate::settings::{InvalidSetting, host_port, positive, within};

/// What the OpenIGTLink sender is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IgtlStream {
    /// SUPRA's OpenIGTLink output: IMAGE device `IGTL`, no tracking (the pose is the robot's).
    #[default]
    Supra,
    /// PLUS Server's `Image_Reference` (the `ImageToReference` matrix embedded in each IMAGE).
    PlusImageReference,
    /// PLUS Server's image plus `ProbeToTracker` (and `ReferenceToTracker`) TRANSFORMs.
    PlusTransforms,
}

/// The settings of an OpenIGTLink ultrasound input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IgtlSourceSettings {
    /// `host:port` of the sender's OpenIGTLink server (SUPRA and PLUS Server listen on 18944).
    pub address: String,
    /// What the sender is.
    pub stream: IgtlStream,
    /// IMAGE device name; absent: the name the sender really uses for that stream (`IGTL` for SUPRA,
    /// `Image_Reference` / `Image_Image` for PLUS Server, which names IMAGEs
    /// `<Name>_<EmbeddedTransformToFrame>`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image_device: Option<String>,
    /// `plus_transforms`: device name of `ProbeToTracker`.
    pub probe_to_tracker: String,
    /// `plus_transforms`: device name of `ReferenceToTracker`; empty = compound in the tracker frame.
    pub reference_to_tracker: String,
    /// `plus_transforms`: largest time between an image and the transform used for it, s.
    pub pairing_tolerance_s: f64,
    /// The probe calibration `ImageToProbe` (PLUS name; marus `probe_from_image`), row-major 4x4, mm per
    /// pixel inside; absent: the IMAGE's spacing with the probe origin at the middle of the top row.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub image_to_probe: Option<Vec<f64>>,
    /// How to convert the sender's timestamps.
    pub clock: DeviceClock,
    /// Largest message body accepted, MiB (larger ones are refused before any allocation).
    pub max_body_mib: u64,
    /// Timeout of one connection attempt, s.
    pub connect_timeout_s: f64,
    /// Most messages buffered for the controller.
    pub queue_messages: usize,
}

impl Default for IgtlSourceSettings {
    fn default() -> Self {
        Self {
            address: "localhost:18944".into(),
            stream: IgtlStream::Supra,
            image_device: None,
            probe_to_tracker: device_names::PLUS_PROBE_TO_TRACKER.into(),
            reference_to_tracker: device_names::PLUS_REFERENCE_TO_TRACKER.into(),
            pairing_tolerance_s: 0.05,
            image_to_probe: None,
            clock: DeviceClock::Auto,
            max_body_mib: 64,
            connect_timeout_s: 2.0,
            queue_messages: 512,
        }
    }
}

impl IgtlSourceSettings {
    /// Checks every value; keys are relative to the settings' table.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        host_port("address", &self.address)?;
        if let Some(values) = &self.image_to_probe {
            let affine = values.len() == 16
                && values.iter().all(|v| v.is_finite())
                && values[12..16] == [0.0, 0.0, 0.0, 1.0];
            if !affine {
                return Err(InvalidSetting::new(
                    "image_to_probe",
                    "must be 16 finite numbers, a row-major affine 4x4 (last row 0 0 0 1)",
                ));
            }
        }
        if self.stream == IgtlStream::PlusTransforms {
            if self.image_to_probe.is_none() {
                return Err(InvalidSetting::new(
                    "image_to_probe",
                    "is required with stream = \"plus_transforms\" (PLUS's ImageToProbe)",
                ));
            }
            if self.probe_to_tracker.is_empty() {
                return Err(InvalidSetting::new("probe_to_tracker", "must not be empty"));
            }
            positive("pairing_tolerance_s", self.pairing_tolerance_s)?;
        }
        within("max_body_mib", self.max_body_mib, 1..=1024)?;
        positive("connect_timeout_s", self.connect_timeout_s)?;
        within("queue_messages", self.queue_messages, 1..=65_536)
    }

    /// The source's configuration (call on validated settings).
    pub fn stream_config(&self) -> UltrasoundStreamConfig {
        let calibration = self
            .image_to_probe
            .as_deref()
            .map_or(ProbeCalibration::FromImageSpacing, |v| {
                ProbeCalibration::Matrix(Matrix4::from_row_slice(v))
            });
        let (default_device, pose) = match self.stream {
            IgtlStream::Supra => (device_names::SUPRA_IMAGE, PoseSource::Robot),
            IgtlStream::PlusImageReference => {
                (device_names::PLUS_IMAGE_REFERENCE, PoseSource::EmbeddedInImage)
            }
            IgtlStream::PlusTransforms => (
                device_names::PLUS_IMAGE_IMAGE,
                PoseSource::Transforms {
                    probe_to_tracker: self.probe_to_tracker.clone(),
                    reference_to_tracker: (!self.reference_to_tracker.is_empty())
                        .then(|| self.reference_to_tracker.clone()),
                    tolerance_s: self.pairing_tolerance_s,
                },
            ),
        };
        UltrasoundStreamConfig {
            address: self.address.clone(),
            image_device: Some(self.image_device.clone().unwrap_or_else(|| default_device.into())),
            pose,
            calibration,
            clock: self.clock,
            client: ClientOptions {
                read: ReadOptions {
                    max_body_bytes: self.max_body_mib << 20,
                    ..ReadOptions::default()
                },
                connect_timeout: Duration::from_secs_f64(self.connect_timeout_s),
                queue_capacity: self.queue_messages,
                ..ClientOptions::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without `image_device`, each stream listens for the IMAGE name its sender really sends: SUPRA's
    /// `IGTL`, and PLUS Server's `<Name>_<EmbeddedTransformToFrame>`.
    #[test]
    fn default_image_devices_are_the_senders_own_names() {
        let device = |stream| {
            IgtlSourceSettings {
                stream,
                image_to_probe: Some(vec![
                    0.1, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                ]),
                ..IgtlSourceSettings::default()
            }
            .stream_config()
            .image_device
        };
        assert_eq!(device(IgtlStream::Supra).as_deref(), Some("IGTL"));
        assert_eq!(
            device(IgtlStream::PlusImageReference).as_deref(),
            Some("Image_Reference")
        );
        assert_eq!(device(IgtlStream::PlusTransforms).as_deref(), Some("Image_Image"));
    }

    #[test]
    fn bad_values_name_their_key() {
        let key = |settings: IgtlSourceSettings| settings.validate().expect_err("invalid").key;
        let defaults = IgtlSourceSettings::default;
        assert_eq!(defaults().validate(), Ok(()));
        assert_eq!(
            key(IgtlSourceSettings {
                address: "localhost".into(),
                ..defaults()
            }),
            "address"
        );
        assert_eq!(
            key(IgtlSourceSettings {
                stream: IgtlStream::PlusTransforms,
                ..defaults()
            }),
            "image_to_probe"
        );
        assert_eq!(
            key(IgtlSourceSettings {
                max_body_mib: 0,
                ..defaults()
            }),
            "max_body_mib"
        );
        assert_eq!(
            key(IgtlSourceSettings {
                queue_messages: 0,
                ..defaults()
            }),
            "queue_messages"
        );
        let clock: IgtlSourceSettings = toml::from_str("clock = \"relative\"\n").expect("valid table");
        assert_eq!(clock.clock, DeviceClock::Relative);
        assert!(toml::from_str::<IgtlSourceSettings>("clock = \"gps\"\n").is_err());
    }
}
