//! One ROS 1 node per device: roslibrust's native client on a small tokio runtime owned by the driver, so
//! the device traits stay synchronous. Every blocking wait has a timeout and maps to a [`DeviceError`].
//!
//! The driver's sync methods `block_on` this runtime: they must not be called from inside another tokio
//! runtime (the controller is synchronous).

use std::future::Future;
use std::time::Duration;

use roslibrust::ros1::NodeHandle;
use roslibrust::{RosMessageType, RosServiceType};

use crate::device::DeviceError;

/// A connected node and the runtime its I/O runs on.
pub(crate) struct RosNode {
    /// The node (cheap to clone; the last clone dropped unregisters it).
    pub handle: NodeHandle,
    device: String,
    // Declared last: dropped after the handle, whose unregistration runs on it.
    runtime: tokio::runtime::Runtime,
}

pub(crate) fn disconnected(device: &str, reason: impl std::fmt::Display) -> DeviceError {
    DeviceError::Disconnected {
        device: device.to_string(),
        reason: reason.to_string(),
    }
}

pub(crate) fn protocol(device: &str, message: impl Into<String>) -> DeviceError {
    DeviceError::Protocol {
        device: device.to_string(),
        message: message.into(),
    }
}

impl RosNode {
    /// Starts the runtime and registers `node_name` with the master at `master_uri`.
    pub fn connect(
        device: &str,
        master_uri: &str,
        node_name: &str,
        timeout_s: f64,
    ) -> Result<Self, DeviceError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name(format!("ros-{device}"))
            .enable_all()
            .build()
            .map_err(|source| DeviceError::Io {
                device: device.to_string(),
                source,
            })?;
        let handle = runtime
            .block_on(async {
                tokio::time::timeout(
                    Duration::from_secs_f64(timeout_s),
                    NodeHandle::new(master_uri, node_name),
                )
                .await
            })
            .map_err(|_| DeviceError::Timeout {
                device: device.to_string(),
                waited_s: timeout_s,
            })?
            .map_err(|e| {
                disconnected(
                    device,
                    format!("cannot register node {node_name} with {master_uri}: {e}"),
                )
            })?;
        Ok(Self {
            handle,
            device: device.to_string(),
            runtime,
        })
    }

    /// Runs `future` to completion on the node's runtime.
    pub fn block_on<F: Future>(&self, future: F) -> F::Output {
        self.runtime.block_on(future)
    }

    /// Runs `future` on the node's runtime in the background.
    pub fn spawn<F>(&self, future: F) -> tokio::task::JoinHandle<F::Output>
    where
        F: Future + Send + 'static,
        F::Output: Send + 'static,
    {
        self.runtime.spawn(future)
    }

    /// A runtime handle, for tasks that spawn further tasks.
    pub fn runtime_handle(&self) -> tokio::runtime::Handle {
        self.runtime.handle().clone()
    }

    /// Subscribes to `topic` (a global name).
    pub fn subscribe<T: RosMessageType>(
        &self,
        topic: &str,
        queue_size: usize,
    ) -> Result<roslibrust::ros1::Subscriber<T>, DeviceError> {
        self.block_on(self.handle.subscribe::<T>(topic, queue_size))
            .map_err(|e| disconnected(&self.device, format!("cannot subscribe to {topic}: {e}")))
    }

    /// Advertises `topic` (a global name).
    pub fn advertise<T: RosMessageType>(
        &self,
        topic: &str,
        queue_size: usize,
    ) -> Result<roslibrust::ros1::Publisher<T>, DeviceError> {
        self.block_on(self.handle.advertise::<T>(topic, queue_size, false))
            .map_err(|e| disconnected(&self.device, format!("cannot advertise {topic}: {e}")))
    }

    /// Calls `service` once, waiting at most `timeout_s` for the lookup, the connection and the answer.
    pub fn call_service<S: RosServiceType>(
        &self,
        service: &str,
        request: &S::Request,
        timeout_s: f64,
    ) -> Result<S::Response, DeviceError> {
        self.block_on(call_service_async::<S>(
            self.handle.clone(),
            self.device.clone(),
            service.to_string(),
            request.clone(),
            timeout_s,
        ))
    }
}

/// [`RosNode::call_service`] for use inside the runtime's tasks. A fresh client per call: the calls are
/// rare (mode switches, limits), and a robot application restarted in between is then found again.
pub(crate) async fn call_service_async<S: RosServiceType>(
    handle: NodeHandle,
    device: String,
    service: String,
    request: S::Request,
    timeout_s: f64,
) -> Result<S::Response, DeviceError> {
    let call = async {
        let client = handle
            .service_client::<S>(&service)
            .await
            .map_err(|e| disconnected(&device, format!("service {service} is not available: {e}")))?;
        client
            .call(&request)
            .await
            .map_err(|e| disconnected(&device, format!("service {service} failed: {e}")))
    };
    tokio::time::timeout(Duration::from_secs_f64(timeout_s), call)
        .await
        .map_err(|_| DeviceError::Timeout {
            device: device.clone(),
            waited_s: timeout_s,
        })?
}
