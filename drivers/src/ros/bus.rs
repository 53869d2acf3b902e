//! Whether a topic this node publishes is really being received by a given node: that node holds a
//! connection from this one.
//!
//! roslibrust's `Publisher::has_connected_clients` cannot say: it counts the receivers of the
//! publication's internal channel, and the publication's own connection-accepting task always holds one,
//! so it is true from `advertise` on, before any subscriber has connected; nor would any subscriber do
//! (a `rostopic echo` is not the robot). The ROS 1 APIs answer instead, as `rosnode info` does:
//!
//! ```text
//!   master  lookupNode(node)     -> the node's XML-RPC server
//!   node    getBusInfo           -> its connections: an inbound ("i") one on the topic whose
//!                                   publisher is this node's URI means it receives our messages
//! ```
//!
//! rosjava (`iiwa_stack`'s side) lists a subscriber connection once its TCP link to the publisher is
//! up; rospy lists it when the connection is requested, just before the link comes up; roscpp once it
//! is connected. A caller that must not lose the first messages therefore still waits a few periods
//! after the connection first shows.

use std::time::Duration;

use serde_xmlrpc::Value;

/// How long one XML-RPC call may take before the check counts as failed.
const CALL_TIMEOUT: Duration = Duration::from_secs(1);

/// The slave and master API calls this module makes, on one HTTP client.
pub(crate) struct BusProbe {
    http: reqwest::Client,
    master_uri: String,
    caller_id: String,
    /// This node's XML-RPC URI, as the master hands it to subscribers.
    own_uri: String,
}

impl BusProbe {
    /// A probe for node `caller_id`, reachable at `own_uri`, registered with `master_uri`.
    pub fn new(master_uri: &str, caller_id: &str, own_uri: &str) -> Result<Self, String> {
        let http = reqwest::Client::builder()
            .timeout(CALL_TIMEOUT)
            .build()
            .map_err(|e| format!("cannot build an HTTP client: {e}"))?;
        Ok(Self {
            http,
            master_uri: master_uri.to_string(),
            caller_id: caller_id.to_string(),
            own_uri: own_uri.to_string(),
        })
    }

    /// Whether node `subscriber` (a global name) holds a connection on `topic` from this node.
    pub async fn receives(&self, subscriber: &str, topic: &str) -> Reception {
        let uri: String = match self
            .call(
                &self.master_uri,
                "lookupNode",
                vec![self.caller_id.clone().into(), subscriber.into()],
            )
            .await
        {
            Ok(uri) => uri,
            Err(CallError::Refused(why)) => {
                return Reception::NotConnected(format!("the master does not know {subscriber}: {why}"));
            }
            Err(CallError::Unreachable(e)) => {
                return Reception::Unknown(format!("the master's lookupNode: {e}"));
            }
        };
        match self
            .call::<Vec<Vec<Value>>>(&uri, "getBusInfo", vec![self.caller_id.clone().into()])
            .await
        {
            Ok(connections) if connections.iter().any(|c| inbound_from(c, topic, &self.own_uri)) => {
                Reception::Connected
            }
            Ok(_) => Reception::NotConnected(format!("{subscriber} has no connection to {topic} from marus")),
            // A crashed node the master still lists: not connected.
            Err(CallError::Refused(e) | CallError::Unreachable(e)) => {
                Reception::NotConnected(format!("{subscriber} at {uri} does not answer getBusInfo: {e}"))
            }
        }
    }

    /// One XML-RPC call of the ROS APIs, answered `(code, status message, value)`; `code` 1 is success.
    async fn call<T: serde::de::DeserializeOwned>(
        &self,
        uri: &str,
        method: &str,
        params: Vec<Value>,
    ) -> Result<T, CallError> {
        let unreachable = |e: &dyn std::fmt::Display| CallError::Unreachable(e.to_string());
        let body = serde_xmlrpc::request_to_string(method, params).map_err(|e| unreachable(&e))?;
        let text = self
            .http
            .post(uri)
            .body(body)
            .send()
            .await
            .map_err(|e| unreachable(&e))?
            .text()
            .await
            .map_err(|e| unreachable(&e))?;
        let (code, message, value) =
            serde_xmlrpc::response_from_str::<(i32, String, T)>(&text).map_err(|e| unreachable(&e))?;
        if code != 1 {
            return Err(CallError::Refused(format!("{method} answered {code}: {message}")));
        }
        Ok(value)
    }
}

/// What [`BusProbe::receives`] found out.
pub(crate) enum Reception {
    /// The node holds a connection from this one.
    Connected,
    /// It does not (it is unknown to the master, has crashed, or has not connected yet): why.
    NotConnected(String),
    /// The master could not be asked: why.
    Unknown(String),
}

/// Why an XML-RPC call gave no value.
enum CallError {
    /// No answer, or not one of the ROS APIs'.
    Unreachable(String),
    /// An answer with a failure code (such as an unknown node).
    Refused(String),
}

/// Whether one `getBusInfo` entry, `[id, destination, direction, transport, topic, ...]`, is an inbound
/// connection on `topic` from the publisher at `publisher_uri`. rospy gives the id as an integer,
/// rosjava as a string; a URI may or may not end in `/`.
fn inbound_from(entry: &[Value], topic: &str, publisher_uri: &str) -> bool {
    let text = |i: usize| match entry.get(i) {
        Some(Value::String(s)) => Some(s.as_str()),
        _ => None,
    };
    let same_uri = |a: &str, b: &str| a.trim_end_matches('/') == b.trim_end_matches('/');
    text(2) == Some("i") && text(4) == Some(topic) && text(1).is_some_and(|d| same_uri(d, publisher_uri))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(id: Value, destination: &str, direction: &str, topic: &str) -> Vec<Value> {
        vec![
            id,
            destination.into(),
            direction.into(),
            "TCPROS".into(),
            topic.into(),
        ]
    }

    #[test]
    fn an_inbound_connection_from_this_node_is_recognised_in_either_clients_form() {
        let ours = "http://127.0.0.1:40123";
        let topic = "/iiwa/command/CartesianPose";
        // rospy: integer id, the URI the master handed out.
        assert!(inbound_from(&entry(Value::Int(3), ours, "i", topic), topic, ours));
        // rosjava: string id, java.net.URI's rendering with a trailing slash.
        assert!(inbound_from(
            &entry("0".into(), "http://127.0.0.1:40123/", "i", topic),
            topic,
            ours
        ));
        // Another publisher, another topic, or the node's own outbound connection do not count.
        assert!(!inbound_from(
            &entry(Value::Int(3), "http://127.0.0.1:40124", "i", topic),
            topic,
            ours
        ));
        assert!(!inbound_from(
            &entry(Value::Int(3), ours, "i", "/iiwa/command/CartesianPoseLin"),
            topic,
            ours
        ));
        assert!(!inbound_from(
            &entry(Value::Int(3), ours, "o", topic),
            topic,
            ours
        ));
        assert!(!inbound_from(&[Value::Int(3)], topic, ours));
    }
}
